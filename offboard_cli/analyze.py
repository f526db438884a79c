"""`offboard analyze`: a flight's tracking metrics recomputed from its recorded files alone (the
estimate, the reference and, when recorded, the simulator's ground truth: `offboard.records.analysis`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from offboard.command.errors import UserError
from offboard.command.output_paths import Outputs, check_output_file, shown, write_atomic


def register(sub) -> None:
    p = sub.add_parser(
        "analyze",
        help="recompute a flight's RMS errors (vs estimate, vs ground truth) from its recorded files",
        description="Recompute the RMS of |p - p_ref| over t >= 10 s of a flight from its files: "
        "against the vehicle's estimate (flight.csv), against the simulator's ground truth "
        "(HIL_STATE_QUATERNION / SIM_STATE in a tlog) and the estimate's own error. DIR_OR_TLOG: a "
        "run directory (flight.csv, and second-link.tlog or flight.tlog for the truth) or a tlog "
        "with a flight.csv beside it. Several: one column per flight, side by side (our controller "
        "and `--baseline position` on the same config, or a recorded native flight).",
    )
    p.add_argument("target", metavar="DIR_OR_TLOG", nargs="+")
    p.add_argument(
        "--second-link", metavar="TLOG", help="the tlog that carries the truth (default: see above; one target only)"
    )
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    p.epilog = (
        "a flight.csv cut mid-line (a killed process, a full disk) is analysed up to its last complete row, "
        "with a warning saying where it was cut. exit codes: 0 done, 2 usage or an input that cannot be "
        "analysed, 7 analysed but --json could not be written (a full disk)"
    )
    p.set_defaults(func=run_analyze)


def _mm(value) -> str:
    return f"{value * 1000:9.1f}"


def format_table(res: dict) -> str:
    """The figures as the table `offboard analyze` prints (mm)."""
    truth = f"{res['truth_source']}, on {res['truth_rows']} rows" if "truth_source" in res else "none recorded"
    lines = [
        f"record: {res['record']}, {res['rows']} rows at t >= {res['t_from_s']:g} s",
        f"truth:  {truth}",
        f"{'RMS over t >= 10 s [mm]':<32}{'|e|':>9}{'x':>9}{'y':>9}{'z':>9}",
    ]
    rows = [("vs the estimate", "rms_vs_estimate")]
    if "truth_source" in res:
        rows += [("vs the ground truth", "rms_vs_truth"), ("the estimate's own error", "estimate_error_rms")]
    for label, key in rows:
        lines.append(f"{label:<32}{_mm(res[key + '_m'])}" + "".join(_mm(v) for v in res[key + "_axes_m"]))
    return "\n".join(lines)


def flown_by(target: str) -> str:
    """Who flew a recorded flight, from the summary.json beside its flight.csv: our controller, or
    the autopilot's own position controller (`--baseline position`); unknown without a summary."""
    path = Path(target)
    summary = (path if path.is_dir() else path.parent) / "summary.json"
    if not summary.is_file():
        return "(no summary)"
    try:
        baseline = json.loads(summary.read_text()).get("baseline")
    except (OSError, ValueError, AttributeError):
        return "(no summary)"
    return "ours" if baseline is None else f"autopilot ({baseline})"


def format_side_by_side(targets: list[str], results: list[dict]) -> str:
    """Several flights' figures, one column each (mm); '-' where a flight has no truth."""
    width = max(24, *(len(Path(t).name) + 2 for t in targets))
    head = f"{'RMS over t >= 10 s [mm]':<32}" + "".join(f"{Path(t).name:>{width}}" for t in targets)
    lines = [head, f"{'flown by':<32}" + "".join(f"{flown_by(t):>{width}}" for t in targets)]
    lines.append(f"{'rows at t >= 10 s':<32}" + "".join(f"{r['rows']:>{width}}" for r in results))
    labels = [
        ("vs the estimate", "rms_vs_estimate_m"),
        ("vs the ground truth", "rms_vs_truth_m"),
        ("the estimate's own error", "estimate_error_rms_m"),
    ]
    for label, key in labels:
        cells = [f"{1000 * r[key]:.1f}" if "truth_source" in r or key == "rms_vs_estimate_m" else "-" for r in results]
        lines.append(f"{label:<32}" + "".join(f"{c:>{width}}" for c in cells))
    return "\n".join(lines)


def run_analyze(args: argparse.Namespace) -> int:
    from offboard.records.analysis import AnalysisError, analyze_inputs, nan_to_none  # numpy, pymavlink: on demand

    if len(args.target) > 1 and args.second_link:
        raise UserError("--second-link goes with one target only")
    inputs = [*args.target, *(str(Path(t) / "flight.csv") for t in args.target), args.second_link]
    check_output_file(args.json, "--json", inputs)  # before reading anything
    try:
        results = [analyze_inputs(t, args.second_link) for t in args.target]
    except AnalysisError as exc:
        raise UserError(str(exc)) from None
    for r in results:
        if "record_cut" in r:  # a killed process or a full disk: the complete rows are analysed
            cut = r["record_cut"]
            print(
                f"offboard analyze: warning: {shown(r['record'])}: {cut['why']} at byte {cut['at_byte']}: "
                f"read the {cut['rows_read']} complete rows before it",
                file=sys.stderr,
            )
    if len(results) == 1:
        print(format_table(results[0]))
    else:
        print(format_side_by_side(args.target, results))
    if args.json:
        out = results[0] if len(results) == 1 else [dict(r, target=t) for t, r in zip(args.target, results)]
        outputs = Outputs()
        outputs.attempt(
            "--json", args.json, lambda: write_atomic(args.json, json.dumps(nan_to_none(out), indent=1) + "\n")
        )
        outputs.check("the figures are above")
    return 0
