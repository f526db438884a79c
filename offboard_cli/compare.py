"""`offboard compare`: the paper's simulation study in-process (Methods 1, 2, 3) and a table shaped
like the paper's Table 2."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from offboard.command.output_paths import Outputs, atomic_path, check_output_dir, check_output_file, shown, write_atomic
from offboard.command.progress import Progress
from offboard.config.default_path import DEFAULT_CONFIG
from offboard_cli.fly import add_path_option, path_overrides

if TYPE_CHECKING:  # the law and the configuration machinery load when a study runs, not for --help
    from offboard.control.outer_loop import Method

LABELS = {  # by Method's value (a str enum: Method.ADAPTIVE finds "adaptive")
    "adaptive": "Proposed adaptive (Method 1)",
    "non_adaptive": "Non-adaptive (Method 2)",
    "pd": "PD control (Method 3)",
}


def register(sub) -> None:
    p = sub.add_parser(
        "compare",
        help="run the paper's study in-process: Methods 1, 2, 3 and a Table 2",
        description="Fly the config's scenario in-process with the adaptive law (Method 1), the "
        "same law without adaptation (Method 2) and a PD controller (Method 3), at the preset's "
        "loop rates, and print a table shaped like the paper's Table 2.",
        epilog="exit codes: 0 every run completed, 2 usage/config, 5 a run ended early (a link failsafe or a "
        "divergence: its row's Outcome says which, when and why; the table, --json, --record and --plots are "
        "written first)",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        default=str(DEFAULT_CONFIG),
        help="TOML file (default: configs/paper.toml)",
    )
    p.add_argument("--preset", metavar="NAME", help="preset of the file (default: its default_preset)")
    add_path_option(p)
    p.add_argument(
        "--methods", default="adaptive,non_adaptive,pd", help="comma-separated subset of adaptive,non_adaptive,pd"
    )
    p.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one config value (TOML syntax), e.g. --set position.adapt_lambda=1.0",
    )
    p.add_argument(
        "--engine",
        choices=("auto", "kernel", "reference"),
        default="auto",
        help="auto (default): the compiled kernel (sim/kernel, numba) where it flies the config exactly, "
        "else the readable reference loop; kernel: only the kernel (an error where it cannot); reference: "
        "sim.closed_loop.run",
    )
    p.add_argument(
        "--link",
        metavar="KEY=VALUE,...",
        help="impair the link between the outer and the inner loop (sim.link_impairment.LinkImpairment), "
        "e.g. --link telemetry_latency_s=0.03,setpoint_loss=0.2,seed=11 (what a campaign prints to re-fly a flight)",
    )
    p.add_argument("--json", metavar="FILE", help="write the metrics as JSON")
    p.add_argument("--plots", metavar="DIR", help="write PNG figures")
    p.add_argument("--record", metavar="DIR", help="write one CSV per run")
    p.set_defaults(func=run_compare)


def _methods(text: str) -> list[Method]:
    from offboard.command.errors import UserError
    from offboard.control.outer_loop import Method

    out = []
    for name in text.split(","):
        try:
            out.append(Method(name.strip()))
        except ValueError:
            raise UserError(f"--methods: unknown method {name.strip()!r} (adaptive, non_adaptive, pd)") from None
    return out


def parse_link(text: str | None):
    """--link KEY=VALUE,... as a LinkImpairment (None without one); a bad key, a value that is not
    a number or one outside its range (sim.link_impairment.FIELD_RANGES) is a UserError (exit 2)."""
    from offboard.command.errors import UserError
    from sim.campaign.keys import CampaignInputError
    from sim.campaign.keys import parse_link as parse_fields
    from sim.link_impairment import checked

    if text is None:
        return None
    try:
        return checked(parse_fields(text))
    except CampaignInputError as exc:
        raise UserError(str(exc)) from None
    except ValueError as exc:
        raise UserError(f"--link {exc}") from None


FAILSAFE_EXIT = 5  # as `offboard fly` / `sim` exit on a failsafe (offboard/runner/outcome.py)


def outcome_of(res) -> tuple[str, str]:
    """(outcome, how it ended) of one run: completed, failsafe (the link's rule ended it: the
    runner's stale-telemetry hold, the autopilot's offboard loss) or diverged, with when and why."""
    if res.failsafe:
        return "failsafe", f"failsafe at {res.diverged_at_s:.2f} s: {res.divergence_reason.removeprefix('failsafe: ')}"
    if res.diverged:
        return "diverged", f"diverged at {res.diverged_at_s:.2f} s: {res.divergence_reason}"
    return "completed", "completed"


def run_compare(args: argparse.Namespace) -> int:
    from offboard.command.errors import UserError
    from offboard.config import loading as config_mod
    from offboard.config.presets import parse_overrides
    from offboard.records.metrics import table2

    overrides = parse_overrides(args.set)
    for section, table in path_overrides(args).items():  # --path wins over --set
        overrides[section] = {**overrides.get(section, {}), **table}
    cfg = config_mod.load(args.config, args.preset, overrides=overrides)
    if cfg.margin_warning:  # [scenario] barrier_margin = "report": flown to show what happens
        print(f"offboard compare: warning: the barrier's margin does not hold: {cfg.margin_warning}", file=sys.stderr)
    methods = _methods(args.methods)
    impairment = parse_link(args.link)
    check_outputs(args)  # before anything flies
    said: set[str] = set()  # each fallback reason once
    results = {method: _fly(cfg, method, impairment, args.engine, said) for method in methods}

    outputs = Outputs()
    runs = {}
    for method, res in results.items():
        # a run that ended early (a divergence, a failsafe) has no steady state
        m = table2(res.record, cfg.bounds, diverged=res.diverged, corridor=cfg.corridor)
        if res.failsafe:
            m.update(steady_state_error_m=[None] * 3, steady_state_yaw_error_rad=None)
            m.update(settling_time_s=None, rms_position_error_m=None)
        outcome, ended = outcome_of(res)
        record_path = None
        if args.record:
            path = Path(args.record) / f"{cfg.preset}-{method.value}.csv"
            if outputs.attempt("--record", path, _write_csv, res.record, path):
                record_path = str(path)
        runs[method.value] = {
            "outcome": outcome,
            "ended": ended,
            "failsafe": res.failsafe,
            "diverged": res.diverged,
            "diverged_at_s": res.diverged_at_s,
            "divergence_reason": res.divergence_reason or None,
            **m,
            "wall_time_s": res.wall_time_s,
            "record": record_path,
        }

    print(format_table(cfg, runs))
    if args.json:
        doc = {"config": cfg.path, "preset": cfg.preset, "runs": runs}
        if outputs.attempt("--json", args.json, lambda: write_atomic(args.json, json.dumps(_jsonable(doc), indent=2))):
            print(f"metrics: {shown(args.json)}")
    if args.record and any(r["record"] for r in runs.values()):
        print(f"records: {shown(args.record)}/")
    if args.plots:
        from offboard.records.plots import write_plots

        paths = outputs.attempt(
            "--plots",
            args.plots,
            lambda: write_plots(
                {m.value: r.record for m, r in results.items()},
                cfg.bounds,
                args.plots,
                title=f"[{cfg.preset}]",
                corridor=cfg.corridor,
            ),
        )
        if paths is not None:
            print(f"plots:   {shown(args.plots)}/ ({len(paths)} figures)")
    unfinished = [f"{name}: {r['ended']}" for name, r in runs.items() if r["outcome"] != "completed"]
    if unfinished:  # the table and the records are written; the exit code says it too
        lost = [f"not written: {f}" for f in outputs.failed]
        raise UserError("; ".join(unfinished + lost), FAILSAFE_EXIT)
    outputs.check("the table is above")
    return 0


def check_outputs(args: argparse.Namespace) -> None:
    """--json, --record and --plots refused (exit 2) before anything flies when they cannot be
    written (offboard.command.output_paths); --json may not overwrite the config or the path file."""
    check_output_file(args.json, "--json", inputs=(args.config, getattr(args, "path", None)))
    check_output_dir(args.record, "--record")
    check_output_dir(args.plots, "--plots")


def _write_csv(record, path: Path) -> Path:
    with atomic_path(path) as tmp:
        record.write_csv(tmp)
    return path


def _fly(cfg, method: Method, impairment, engine: str, said: set[str]):
    """One method's flight by the chosen engine (auto: the kernel where unsupported_reason allows)."""
    from offboard.command.errors import UserError
    from sim.closed_loop import run

    use_kernel = engine != "reference" and _kernel_can_fly(cfg, method, engine, said)
    with Progress(f"{method.value:>12} {cfg.duration_s:.0f} s simulated") as bar:
        if use_kernel:
            from sim.kernel import warm_up

            warm_up()  # one line on stderr when it compiles, nothing from the on-disk cache
            res = _kernel_run(cfg, method, impairment)
        else:
            try:
                res = run(cfg, method, progress=bar.update, impairment=impairment)
            except ValueError as exc:  # a combination the reference does not model
                raise UserError(f"compare: {exc}") from None
        note = f"{res.wall_time_s:.2f} s wall" + (" (compiled kernel)" if use_kernel else "")
        bar.done(note + (f", DIVERGED at {res.diverged_at_s:.2f} s" if res.diverged else ""))
    return res


def _kernel_can_fly(cfg, method: Method, engine: str, said: set[str]) -> bool:
    """Whether the kernel flies this (auto: say in one line why not; kernel: an error, exit 2)."""
    import sys

    from offboard.command.errors import UserError
    from sim.kernel import available, unsupported_reason

    ok, why = available()
    reason = unsupported_reason(cfg, method) if ok else why
    if reason is None:
        return True
    if engine == "kernel":
        raise UserError(f"--engine kernel: {reason}")
    if reason not in said:
        said.add(reason)
        print(f"compare: the reference loop flies this ({reason})", file=sys.stderr)
    return False


def _kernel_run(cfg, method: Method, impairment):
    """sim.closed_loop.RunResult of the kernel's flight (the same record, row for row)."""
    import time

    from offboard.records.record import COLUMNS, Record
    from sim.batch import fly_batch
    from sim.closed_loop import RunResult

    t0 = time.perf_counter()
    batch = fly_batch([cfg], method, None if impairment is None else [impairment], engine="kernel")
    record = Record(COLUMNS)
    for row in batch.values[0, : batch.rows_flown[0]].tolist():
        record.append(tuple(row))
    at = float(batch.diverged_at_s[0])
    res = RunResult(method, record, bool(batch.diverged[0]), None if math.isnan(at) else at, batch.reasons[0])
    res.failsafe = bool(batch.failsafe[0]) if batch.failsafe is not None else False
    res.wall_time_s = time.perf_counter() - t0
    return res


def _jsonable(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_jsonable(v) for v in x]
    return x


def _num(v, fmt="{:+.4f}"):
    return "-" if v is None else fmt.format(v)


def _len(v: float) -> str:
    """A length in m: 3 decimals, or 3 significant digits once it is huge (a diverged run)."""
    return f"{v:.3f}" if abs(v) < 1e3 else f"{v:.3g}"


def _ended(r: dict) -> str:
    """The Outcome cell: completed, or how and when the run ended (a long reason cut short)."""
    text = r.get("ended") or r.get("outcome") or "completed"
    return text if len(text) <= 72 else text[:69] + "..."


def format_table(cfg, runs: dict) -> str:
    """A text table with the paper's Table 2 columns and ours (RMS, max |position|)."""
    head = (
        f"Table 2 [{cfg.preset}] {Path(cfg.path).name}: outer {cfg.rates.outer_hz:g} Hz, inner "
        f"{cfg.rates.inner_hz:g} Hz, plant {cfg.rates.plant_hz:g} Hz, {cfg.duration_s:g} s"
    )
    cols = (
        "Method",
        "Outcome",
        "Bound violation",
        "Max steady-state error (x, y, z) mm",
        "Yaw mrad",
        "Settling s",
        "RMS mm",
        "max |x|,|y|,|z| m",
    )
    rows = []
    for name, r in runs.items():
        label = LABELS[name]
        if r["bound_violation"]:
            worst = max(range(3), key=lambda i: r["max_abs_position_m"][i] or 0)
            viol = f"{'xyz'[worst]} up to {_len(r['max_abs_position_m'][worst])} m"
        else:
            viol = "None"
        sse = r["steady_state_error_m"]
        sse_txt = "-" if sse[0] is None else "(" + ", ".join(f"{1e3 * v:+.3f}" for v in sse) + ")"
        yaw = r["steady_state_yaw_error_rad"]
        rms = r["rms_position_error_m"]
        rows.append(
            (
                label,
                _ended(r),
                viol,
                sse_txt,
                _num(None if yaw is None else 1e3 * yaw, "{:+.4f}"),
                _num(r["settling_time_s"], "{:.2f}"),
                _num(None if rms is None else 1e3 * rms, "{:.3f}"),
                ", ".join(_len(v) for v in r["max_abs_position_m"]),
            )
        )
    widths = [max(len(c), *(len(row[i]) for row in rows)) for i, c in enumerate(cols)]
    line = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    out = [head, line(cols), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [line(row) for row in rows]
    return "\n".join(out)
