"""The `offboard compare` command that re-flies one campaign flight exactly: its config and
preset, every override it flew with as `--set SECTION.KEY=VALUE` (floats as repr: TOML reads back
the same double), its link as `--link FIELD=VALUE,...,seed=S` and its engine."""

from __future__ import annotations

import math
import shlex

from offboard.control.outer_loop import Method
from sim.campaign.keys import format_link
from sim.campaign.plan import Flight


def toml_value(v) -> str:
    """A TOML literal that parses back to exactly v (bool, int, float, str, list of them)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return repr(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(float(v)) if math.isfinite(v) else ("inf" if v > 0 else "-inf")  # numpy's repr differs
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    return toml_value(float(v))  # a numpy scalar


def set_items(overrides: dict) -> list[str]:
    """['SECTION.KEY=VALUE', ...] of a {section: {key: value}} overrides dict, in a stable order."""
    return [f"{s}.{k}={toml_value(v)}" for s in sorted(overrides) for k, v in sorted(overrides[s].items())]


def compare_command(
    flight: Flight, config_path: str, preset: str, method: Method, engine: str, options: frozenset[str], out_dir: str
) -> str:
    """The shell command; `options` are the ones `offboard compare` takes (its --engine and --link
    arrive with the kernel, issue 10 item 1): a link it cannot take yet is a trailing comment."""
    argv = ["offboard", "compare", "--config", config_path, "--preset", preset, "--methods", method.value]
    for item in set_items(flight.overrides):
        argv += ["--set", item]
    tail = ""
    if not flight.link.is_ideal:
        if "--link" in options:
            argv += ["--link", format_link(flight.link)]
        else:
            tail = f"  # and the link {format_link(flight.link)} (needs offboard compare --link)"
    if "--engine" in options:
        argv += ["--engine", engine]
    argv += ["--record", out_dir]
    return shlex.join(argv) + tail
