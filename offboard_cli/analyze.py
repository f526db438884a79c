"""`offboard analyze`: a flight's tracking metrics recomputed from its recorded files alone (the
estimate, the reference and, when recorded, the simulator's ground truth: `offboard.analysis`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from offboard.analysis import AnalysisError, analyze_inputs, nan_to_none
from offboard.errors import UserError


def register(sub) -> None:
    p = sub.add_parser(
        "analyze",
        help="recompute a flight's RMS errors (vs estimate, vs ground truth) from its recorded files",
        description="Recompute the RMS of |p - p_ref| over t >= 10 s of a flight from its files: "
        "against the vehicle's estimate (flight.csv), against the simulator's ground truth "
        "(HIL_STATE_QUATERNION / SIM_STATE in a tlog) and the estimate's own error. DIR_OR_TLOG: a "
        "run directory (flight.csv, and second-link.tlog or flight.tlog for the truth) or a tlog "
        "with a flight.csv beside it.",
    )
    p.add_argument("target", metavar="DIR_OR_TLOG")
    p.add_argument("--second-link", metavar="TLOG", help="the tlog that carries the truth (default: see above)")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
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


def run_analyze(args: argparse.Namespace) -> int:
    try:
        res = analyze_inputs(args.target, args.second_link)
    except AnalysisError as exc:
        raise UserError(str(exc)) from None
    print(format_table(res))
    if args.json:
        Path(args.json).write_text(json.dumps(nan_to_none(res), indent=1) + "\n")
    return 0
