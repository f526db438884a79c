"""`offboard report RUN_DIR`: one self-contained report.html of a flight's or a campaign's
directory (`offboard.records.report`; bokeh is imported only when it runs)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from offboard.command.output_paths import Outputs, check_output_file


def register(sub) -> None:
    p = sub.add_parser(
        "report",
        help="write a run directory's report.html (Table 2, the events, interactive plots)",
        description="Write one self-contained report.html (no network needed) into RUN_DIR: for a flight "
        "(--log-dir of fly / sim) Table 2, the events and failsafes as a timeline and interactive plots of "
        "each axis against its reference and the bounds, the errors, the attitude, the thrust, the telemetry "
        "age and the ground truth when recorded; for a campaign (--out of campaign) Table 2 over the envelope, "
        "the tails and distributions, the failures per bin and the worst flights plotted; for a fleet (--log-dir "
        "of fleet / sim --vehicles) the separation over time against its minimum, the events per vehicle and "
        "each vehicle's flight.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument("--out", metavar="FILE", help="write the page there instead of RUN_DIR/report.html")
    p.epilog = "exit codes: 0 written, 2 RUN_DIR is not a run directory, 7 the page could not be written (a full disk)"
    p.set_defaults(func=run_report)


def run_report(args: argparse.Namespace) -> int:
    from offboard.records.report import REPORT, kind_of, write_report

    run_dir = Path(args.run_dir)
    kind_of(run_dir)  # one line, exit 2, before building anything
    inputs = [
        run_dir / name for name in ("flight.csv", "summary.json", "second-link.tlog", "flight.tlog", "fleet.json")
    ]
    out = check_output_file(args.out or run_dir / REPORT, "--out", inputs)
    outputs = Outputs()
    written = outputs.attempt("--out", out, write_report, run_dir, out)  # type: ignore[arg-type]
    outputs.check()
    print(f"report: {written}")
    return 0


def add_no_report(p: argparse.ArgumentParser, where: str = "the log directory") -> None:
    """`--no-report`: the page written at the end of a command is skipped (args.report_page False)."""
    p.add_argument(
        "--no-report",
        dest="report_page",
        action="store_false",
        help=f"do not write report.html into {where} (offboard report makes it later)",
    )


def page_at_end(run_dir: Path | None, command: str, cfg: Any = None, enabled: bool = True, tlogs: bool = False) -> None:
    """report.html in a run directory at the end of fly, sim, campaign or fleet (offboard.records.report;
    `cfg` what flew, as write_report takes it), its path on stdout. It never changes the command's
    outcome: a page that cannot be made (a full disk, bokeh missing, a summary not written) is one
    line on stderr, and the exit code stays. `tlogs` False: the tlogs are not read (cheap)."""
    if not enabled or run_dir is None:
        return
    from offboard.command.output_paths import os_reason, shown

    try:
        from offboard.records.report import REPORT, write_report

        path = write_report(run_dir, cfg=cfg, tlogs=tlogs)
    except Exception as exc:  # whatever it is, the command's own records are written and stay
        reason = os_reason(exc) if isinstance(exc, OSError) else str(exc) or type(exc).__name__
        print(f"offboard {command}: {shown(run_dir / REPORT)} not written: {reason}", file=sys.stderr)
        return
    print(f"report: {path}")
