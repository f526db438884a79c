"""`offboard report RUN_DIR`: one self-contained report.html of a flight's or a campaign's
directory (`offboard.report`; bokeh is imported only when it runs)."""

from __future__ import annotations

import argparse
from pathlib import Path

from offboard.output_paths import Outputs, check_output_file


def register(sub) -> None:
    p = sub.add_parser(
        "report",
        help="write a run directory's report.html (Table 2, the events, interactive plots)",
        description="Write one self-contained report.html (no network needed) into RUN_DIR: for a flight "
        "(--log-dir of fly / sim) Table 2, the events and failsafes as a timeline and interactive plots of "
        "each axis against its reference and the bounds, the errors, the attitude, the thrust, the telemetry "
        "age and the ground truth when recorded; for a campaign (--out of campaign) Table 2 over the envelope, "
        "the distributions, the failures per bin and the worst flights.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument("--out", metavar="FILE", help="write the page there instead of RUN_DIR/report.html")
    p.epilog = "exit codes: 0 written, 2 RUN_DIR is not a run directory, 7 the page could not be written (a full disk)"
    p.set_defaults(func=run_report)


def run_report(args: argparse.Namespace) -> int:
    from offboard.report import REPORT, kind_of, write_report

    run_dir = Path(args.run_dir)
    kind_of(run_dir)  # one line, exit 2, before building anything
    inputs = [run_dir / name for name in ("flight.csv", "summary.json", "second-link.tlog", "flight.tlog")]
    out = check_output_file(args.out or run_dir / REPORT, "--out", inputs)
    outputs = Outputs()
    written = outputs.attempt("--out", out, write_report, run_dir, out)  # type: ignore[arg-type]
    outputs.check()
    print(f"report: {written}")
    return 0
