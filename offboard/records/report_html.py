"""The pieces every `offboard report` page is made of: the HTML (escaped tables, numbers in mm),
the page itself (offboard.records.report_html._page: the page's own HTML around the bokeh models, BokehJS
inline), the time figures with their legend above the plot, and the records read (flight.csv,
a summary). offboard/records/report.py writes the pages; report_flight.py, report_campaign.py and
report_fleet.py make them."""

from __future__ import annotations

import csv
import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from offboard.command.errors import UserError
from offboard.command.output_paths import shown

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf", "#7f7f7f")
CSS = (
    "body{font-family:sans-serif;margin:1.5em;max-width:1400px}table{border-collapse:collapse;margin:.5em 0}"
    "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}th{background:#f3f3f3}"
    "td.l,th.l{text-align:left}.bad{color:#b00;font-weight:bold}.plot{margin:.6em 0}"
    ".cards{display:flex;flex-wrap:wrap;gap:0 2em}.card p{margin:.6em 0 0}"
    "a{color:#1f5fa8}h2{margin-top:1.4em;border-bottom:1px solid #ddd}h3{margin-top:1.2em}"
)


def _summary(run_dir: Path, name: str = "summary.json") -> dict | None:
    path = run_dir / name
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UserError(f"{shown(path)}: not a readable summary ({exc})") from None
    return doc if isinstance(doc, dict) else None


def _esc(v: Any) -> str:
    return html.escape(str(v))


def _table(head: list[str], rows: list[list[Any]], left: int = 1) -> str:
    def cell(tag: str, i: int, v: Any) -> str:
        return f"<{tag}{' class=l' if i < left else ''}>{_esc(v)}</{tag}>"

    out = ["<table><tr>" + "".join(cell("th", i, h) for i, h in enumerate(head)) + "</tr>"]
    out += ["<tr>" + "".join(cell("td", i, v) for i, v in enumerate(r)) + "</tr>" for r in rows]
    return "".join(out) + "</table>"


def _mm(v: Any, digits: int = 3) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{1e3 * v:.{digits}f}"


def _num(v: Any, digits: int = 3) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def _page(title: str, items: list) -> str:
    """The page: `items` are HTML strings (already escaped) and bokeh models, in order, in one
    column. The HTML is the page's own (its headings and anchors are in the DOM, so a worst flight
    or a vehicle is linkable as #its-id); the models are embedded in one bokeh document (their
    linked ranges stay linked), BokehJS inline."""
    from bokeh.embed import components
    from bokeh.embed.bundle import bundle_for_objs_and_resources
    from bokeh.resources import INLINE

    models = [x for x in items if not isinstance(x, str)]
    script, divs = components(models) if models else ("", ())
    # the parts of BokehJS these models use (~1.3 MB), inline, as bokeh's file_html takes them
    bokehjs = bundle_for_objs_and_resources(models, INLINE).scripts() if models else ""
    body, k = [], 0
    for x in items:
        if isinstance(x, str):
            body.append(x)
        else:
            body.append(f"<div class=plot>{divs[k]}</div>")
            k += 1
    return (
        f"<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8><title>{_esc(title)}</title>"
        f"<style>{CSS}</style>{bokehjs}</head><body>\n" + "\n".join(body) + f"\n{script}</body></html>\n"
    )


def read_columns(path: Path) -> dict[str, np.ndarray]:
    """flight.csv as {column: float array}, its complete rows (a file cut mid-line: up to there)."""
    try:
        text = path.read_bytes().split(b"\0", 1)[0].decode("utf-8", "replace")
    except OSError as exc:
        raise UserError(f"{shown(path)}: cannot read it: {exc.strerror or exc}") from None
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    reader = csv.reader(text.splitlines())
    header = next(reader, [])
    if "t" not in header or "x" not in header:
        raise UserError(f"{shown(path)}: not a flight record (no column t or x)")
    rows = []
    for fields in reader:
        if len(fields) == len(header):
            try:
                rows.append([float(v) for v in fields])
            except ValueError:
                continue
    arr = np.array(rows, dtype=float).reshape(-1, len(header))
    return {name: arr[:, i] for i, name in enumerate(header)}


def _has(cols: dict[str, np.ndarray], *names: str) -> bool:
    return all(n in cols and np.isfinite(cols[n]).any() for n in names)


def _figure(title: str, y_label: str, x_range=None):
    from bokeh.plotting import figure

    kw = {"x_range": x_range} if x_range is not None else {}
    fig = figure(
        title=title,
        height=260,
        sizing_mode="stretch_width",
        x_axis_label="t [s] (scenario)",
        y_axis_label=y_label,
        tools="pan,box_zoom,wheel_zoom,reset,save,hover",
        active_scroll="wheel_zoom",
        min_border_left=70,  # the same for every plot: their time axes line up
        **kw,
    )
    return fig


def _lines(fig, t: np.ndarray, series: list[tuple[str, np.ndarray, str]]) -> None:
    """Each (label, y, dash) as a line against t; the legend above the plot, in a row (it covers
    no trace), an entry clicked hides its line."""
    items = []
    for i, (label, y, dash) in enumerate(series):
        ok = np.isfinite(y) & np.isfinite(t)
        if ok.any():
            r = fig.line(t[ok], y[ok], color=COLOURS[i % len(COLOURS)], line_dash=dash, line_width=1.5)
            items.append((label, r))
    legend_above(fig, items)


def legend_above(fig, items: list[tuple[str, Any]]) -> None:
    """A click-to-hide legend of (label, renderer) placed above the plot area, in a row: outside
    the data (a legend inside the plot covered the first seconds of the traces)."""
    from bokeh.models import Legend, LegendItem  # type: ignore[attr-defined]

    if not items:
        return
    legend = Legend(
        items=[LegendItem(label=label, renderers=[r]) for label, r in items],
        orientation="horizontal",
        click_policy="hide",
        location="top_left",
        label_text_font_size="8pt",
        padding=2,
        spacing=12,
        margin=2,
        border_line_alpha=0.0,
    )
    fig.add_layout(legend, "above")
