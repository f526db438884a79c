"""The `offboard` command line: the one place where the product (`offboard`) and the simulator
(`sim`) are wired together. `offboard` never imports `sim`; this package imports both.

Each subcommand lives in its own module exposing `register(subparsers)`, which adds its parser and
sets `func` to a callable taking the parsed arguments and returning the exit code. Expected
failures (bad config, unreachable endpoint, refused arming) end with one line on stderr and a
non-zero code, never a traceback (`offboard.command.errors.run_guarded`).

Every command builds every parser, so a subcommand module imports only light modules at its top
(argparse, offboard.command.options, the names in offboard.config.default_path, sim.engines, sim.campaign.limits)
and its machinery (numpy, the law, pymavlink, numba) inside the function that runs it: `offboard
--help` is then ~0.2 s, not ~0.9 s (tests/test_architecture.py checks that no SUB --help loads numpy,
matplotlib, numba, pyarrow, dask, pymavlink or mavsdk; benchmarks/bench_startup.py times them).
"""

from __future__ import annotations

import argparse
import sys

import sim.cli
from offboard import __version__
from offboard.command.errors import run_guarded
from offboard_cli import analyze, campaign, compare, fleet, fly, identify, report, sim_job

# in the order --help lists them: the loopback main job, flying an autopilot, the in-process
# study, its campaigns, a flight analysed from its files, its report page, identifying an autopilot's inner loop,
# several vehicles, serving the simulated vehicle
SUBCOMMANDS = (sim_job, fly, compare, campaign, analyze, report, identify, fleet, sim.cli)


def _printable_names() -> None:
    """A file name that is not UTF-8 (Python keeps its bytes as surrogates) printed as escapes, on
    stdout too: a strict stdout raised UnicodeEncodeError on the report after the work was done."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None and getattr(stream, "errors", None) == "strict":
            reconfigure(errors="backslashreplace")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="offboard",
        description="Adaptive position-constrained quadrotor tracking controller over MAVLink "
        "(PX4 / ArduPilot), with a simulated vehicle.",
    )
    parser.add_argument("--version", action="version", version=f"offboard {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in SUBCOMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    _printable_names()
    parser = build_parser()
    args = parser.parse_args(argv)
    return run_guarded(f"offboard {args.command}", args.func, args)
