"""`offboard report`: one self-contained report.html of a run directory, read in a browser.

kind_of tells a flight's directory (flight.csv), a campaign's (summary.json with `groups`) and a
fleet's (fleet.json with `vehicles`) apart; write_report builds the page (report_flight.py,
report_campaign.py, report_fleet.py, each made of report_html.py's pieces) and writes it
atomically. The parts of BokehJS the page uses are embedded inline: the page needs no network.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from offboard.command.errors import UserError
from offboard.command.output_paths import shown, write_atomic
from offboard.records.report_flight import flight_items, flight_page, flight_plots, table2_html, timeline
from offboard.records.report_html import _summary, read_columns

__all__ = ["REPORT", "flight_items", "flight_page", "flight_plots", "kind_of", "read_columns", "table2_html",
           "timeline", "write_report"]  # fmt: skip

REPORT = "report.html"


def kind_of(run_dir: Path) -> str:
    """'flight', 'campaign' or 'fleet'; a UserError (one line, exit 2) for anything else."""
    if not run_dir.is_dir():
        raise UserError(
            f"{shown(run_dir)}: not a directory (a run directory: --log-dir of fly / sim / fleet, --out of campaign)"
        )
    summary = _summary(run_dir)
    if summary is not None and isinstance(summary.get("groups"), list):
        return "campaign"
    fleet = _summary(run_dir, "fleet.json")
    if fleet is not None and isinstance(fleet.get("vehicles"), list):
        return "fleet"
    if (run_dir / "flight.csv").is_file():
        return "flight"
    raise UserError(f"{shown(run_dir)}: not a run directory (no flight.csv, no campaign summary.json, no fleet.json)")


def write_report(run_dir: str | Path, out: str | Path | None = None, cfg: Any = None, tlogs: bool = True) -> Path:
    """Build the report of a run directory and write it atomically; returns its path. `cfg`: what
    flew, when the caller has it (the bounds as flown, overrides included): a flight's Config (fly,
    sim), a fleet's list of the vehicles' Configs, a campaign's {worst record's name: Config}; else
    the bounds come from loading the summaries' config and preset. `tlogs` False (the page
    written at the end of a flight): the tlogs are not read (their parsing is most of the cost); the
    truth figures are then summary.json's, from flight.csv's truth columns."""
    run_dir = Path(run_dir)
    kind = kind_of(run_dir)
    if kind == "campaign":
        from offboard.records.report_campaign import campaign_page

        page = campaign_page(run_dir, cfg)
    elif kind == "fleet":
        from offboard.records.report_fleet import fleet_page

        page = fleet_page(run_dir, cfg, tlogs)
    else:
        page = flight_page(run_dir, cfg, tlogs)
    return write_atomic(Path(out) if out else run_dir / REPORT, page)
