"""`offboard report` of a fleet's directory (`offboard fleet` / `offboard sim --vehicles N`
--log-dir: fleet.json, separation.csv, vehicle-<i>/ with each vehicle's flight.csv and
summary.json): the fleet's outcome and separation figures, a table of the vehicles linking to each
one's section (#vehicle-<i>), the x-y tracks against the references and bounds (fleet frame, x east,
y north, m), each vehicle's distance to its nearest peer over the scenario time against d_min (as
its law saw it: separation.csv), the events of every vehicle on one timeline, and each vehicle's
flight as a single flight's report shows it (offboard.records.report.flight_items: Table 2, the plots),
every plot's time axis shared.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from offboard.command.errors import UserError
from offboard.records.report_flight import flight_items
from offboard.records.report_html import (
    COLOURS,
    _esc,
    _mm,
    _num,
    _page,
    _summary,
    _table,
    legend_above,
    read_columns,
)


def vehicle_dir(run_dir: Path, v: dict) -> Path:
    """Vehicle v's records: vehicle-<i>/ beside fleet.json (a moved directory too), else where
    fleet.json says."""
    here = run_dir / f"vehicle-{v.get('vehicle')}"
    return here if here.is_dir() or not v.get("log_dir") else Path(v["log_dir"])


def vehicle_config(summary: dict | None, i: int, cfgs: list | None):
    """Vehicle i's Config as flown: `cfgs[i]` (the fleet that just flew), else its summary's
    config and preset moved by its formation offset (offboard.fleet.formation.vehicle_config); None when
    it does not load from here."""
    if cfgs is not None and i < len(cfgs):
        return cfgs[i]
    if not summary or not summary.get("config"):
        return None
    try:
        from offboard.config import loading as config
        from offboard.fleet.formation import vehicle_config as moved

        return moved(config.load(summary["config"], summary.get("preset")), i)
    except Exception:  # a moved or edited config: the plots go without the bounds
        return None


def read_separation(path: Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """separation.csv as {vehicle: (scenario t s, distance to the nearest peer m)}, finite rows."""
    out: dict[int, tuple[list[float], list[float]]] = {}
    try:
        with open(path, newline="") as fh:
            for r in csv.DictReader(fh):
                try:
                    i, t, d = int(r["vehicle"]), float(r["t_scenario_s"]), float(r["min_distance_m"])
                except (KeyError, TypeError, ValueError):
                    continue
                if math.isfinite(t) and math.isfinite(d):
                    ts, ds = out.setdefault(i, ([], []))
                    ts.append(t)
                    ds.append(d)
    except OSError:
        return {}
    return {i: (np.array(ts), np.array(ds)) for i, (ts, ds) in sorted(out.items())}


def separation_figure(sep: dict[int, tuple[np.ndarray, np.ndarray]], d_min_m: float | None, x_range=None):
    from bokeh.models import Span  # type: ignore[attr-defined]
    from bokeh.plotting import figure

    kw = {"x_range": x_range} if x_range is not None else {}
    fig = figure(
        title="separation: each vehicle's distance to its nearest peer (as its law saw it) against d_min",
        height=300,
        sizing_mode="stretch_width",
        x_axis_label="t [s] (scenario)",
        y_axis_label="distance [m]",
        tools="pan,box_zoom,wheel_zoom,reset,save,hover",
        active_scroll="wheel_zoom",
        min_border_left=70,
        **kw,
    )
    items = []
    for i, (t, d) in sep.items():
        dash = "solid" if i % 2 == 0 else "dashed"  # two vehicles share one nearest distance: both seen
        items.append((f"vehicle {i}", fig.line(t, d, color=COLOURS[i % len(COLOURS)], line_width=1.5, line_dash=dash)))
    if d_min_m is not None:
        fig.add_layout(Span(location=d_min_m, dimension="width", line_color="black", line_dash="dashed", line_width=2))
        # a legend entry for the span: an invisible line at d_min over the plotted times
        ts = [t for t, _d in sep.values() if t.size]
        t0, t1 = (min(float(t[0]) for t in ts), max(float(t[-1]) for t in ts)) if ts else (0.0, 1.0)
        r = fig.line([t0, t1], [d_min_m, d_min_m], color="black", line_dash="dashed", line_width=2)
        items.append((f"d_min = {d_min_m:g} m", r))
    fig.y_range.start = 0.0  # type: ignore[attr-defined]
    legend_above(fig, items)
    return fig


def tracks_figure(tracks: list[tuple[int, dict[str, np.ndarray], Any]]):
    """x-y of every vehicle (solid) over its reference (dashed) and its bounds' box (dotted)."""
    from bokeh.plotting import figure

    fig = figure(
        title="tracks (solid), references (dashed), bounds (dotted); fleet frame",
        height=460,
        width=560,
        match_aspect=True,
        x_axis_label="x [m] (east)",
        y_axis_label="y [m] (north)",
        tools="pan,box_zoom,wheel_zoom,reset,save",
        active_scroll="wheel_zoom",
    )
    items = []
    for i, cols, cfg in tracks:
        c = COLOURS[i % len(COLOURS)]
        ok = np.isfinite(cols["x"]) & np.isfinite(cols["y"])
        r = fig.line(cols["x"][ok], cols["y"][ok], color=c, line_width=1.8)
        if "x_d" in cols and "y_d" in cols:
            okd = np.isfinite(cols["x_d"]) & np.isfinite(cols["y_d"])
            fig.line(cols["x_d"][okd], cols["y_d"][okd], color=c, line_dash="dashed", line_width=1.5)
        if ok.any():
            fig.scatter([cols["x"][ok][0]], [cols["y"][ok][0]], color=c, size=7)
        if cfg is not None:
            lo, hi = cfg.bounds.lower_m, cfg.bounds.upper_m
            fig.line([lo[0], hi[0], hi[0], lo[0], lo[0]], [lo[1], lo[1], hi[1], hi[1], lo[1]], color=c,
                     line_dash="dotted", line_width=1)  # fmt: skip
        items.append((f"vehicle {i}", r))
    legend_above(fig, items)
    return fig


def events_timeline(events: list[dict]):
    """Every vehicle's events (and failsafe instants) on one plot: a row per vehicle, a colour per
    kind; each vehicle's runner clock since its start (they start together)."""
    from bokeh.models import ColumnDataSource, FactorRange, HoverTool
    from bokeh.plotting import figure

    if not events:
        return None
    rows = list(dict.fromkeys(e["vehicle"] for e in events))
    kinds = list(dict.fromkeys(e["kind"] for e in events))
    fig = figure(
        title="events and failsafes per vehicle (each runner's wall clock since its start)",
        y_range=FactorRange(factors=rows[::-1]),
        height=max(180, 40 * len(rows) + 110),
        sizing_mode="stretch_width",
        x_axis_label="t [s] (runner)",
        tools="pan,box_zoom,wheel_zoom,reset,save",
        min_border_left=70,
    )
    items = []
    for k, kind in enumerate(kinds):
        mine = [e for e in events if e["kind"] == kind]
        src = ColumnDataSource(
            {
                "t": [e["t"] for e in mine],
                "vehicle": [e["vehicle"] for e in mine],
                "kind": [kind] * len(mine),
                "text": [e["text"] for e in mine],
            }
        )
        if kind == "FAILSAFE":  # the instants of a failsafe: red crosses, over the rest
            r = fig.scatter("t", "vehicle", source=src, size=14, color="#b00", marker="x", line_width=3)
        else:
            r = fig.scatter("t", "vehicle", source=src, size=11, color=COLOURS[k % len(COLOURS)], marker="diamond")
        items.append((kind, r))
    fig.add_tools(HoverTool(tooltips=[("t", "@t{0.000} s"), ("", "@vehicle @kind"), ("", "@text")]))
    legend_above(fig, items)
    return fig


def _events_of(i: int, summary: dict | None) -> list[dict]:
    out = []
    for e in (summary or {}).get("events") or []:
        if isinstance(e, dict) and isinstance(e.get("t_s"), (int, float)):
            out.append({"t": float(e["t_s"]), "vehicle": f"vehicle {i}", "kind": str(e.get("kind")),
                        "text": str(e.get("text"))})  # fmt: skip
    fs = (summary or {}).get("failsafe") or {}
    for key in ("last_good_s", "detected_s", "action_s"):
        if isinstance(fs.get(key), (int, float)):
            text = f"{fs.get('fault')}: {key}: {fs.get('detail')}"
            out.append({"t": float(fs[key]), "vehicle": f"vehicle {i}", "kind": "FAILSAFE", "text": text})
    return out


def _header(run_dir: Path, doc: dict, nav: str) -> str:
    keys = ("command", "exit_code", "reason", "halted", "scenario_start_spread_s", "lockstep_waits_timed_out")
    values = [doc.get(k, "-") if doc.get(k) is not None else "-" for k in keys]
    values[keys.index("scenario_start_spread_s")] = _num(doc.get("scenario_start_spread_s"), 4)
    out = [f"<h1>Fleet report: {_esc(run_dir.resolve().name)}</h1>", _table(list(keys), [values], len(keys))]
    cls = "" if doc.get("exit_code") == 0 else " class=bad"
    out.append(f"<p{cls}>{len(doc.get('vehicles') or [])} vehicles: {_esc(doc.get('reason') or '')}</p><p>{nav}</p>")
    sep = doc.get("separation") or {}
    rows = [
        ["least distance to a peer, as the laws saw it [m]", _num(sep.get("min_separation_m"))],
        ["d_min [m]", _num(sep.get("d_min_m"))],
        ["cycles at or under d_min / cycles", f"{sep.get('separation_violations')} / {sep.get('samples')}"],
        ["least distance at equal scenario times, the records [m]", _num(sep.get("aligned_min_m"))],
        ["least distance at equal scenario times, the simulator's truth [m]", _num(sep.get("aligned_min_true_m"))],
    ]
    out.append("<h2 id=separation>Separation</h2>" + _table(["", "fleet"], rows))
    ground = doc.get("ground_check") or {}
    if ground.get("refusal") or ground.get("notes"):
        notes = [ground.get("refusal"), *(ground.get("notes") or [])]
        out.append("<p>ground check: " + "; ".join(_esc(n) for n in notes if n) + "</p>")
    if doc.get("errors"):
        out.append("<p class=bad>" + "<br>".join(_esc(e) for e in doc["errors"]) + "</p>")
    return "".join(out)


def _vehicles_table(doc: dict) -> str:
    head = ["vehicle", "outcome", "reason", "failsafe", "outside the bounds [rows]", "scenario rows", "RMS [mm]"]
    out = ["<h2 id=vehicles>The vehicles</h2><table><tr>" + "".join(f"<th class=l>{h}</th>" for h in head) + "</tr>"]
    for v in doc.get("vehicles") or []:
        i = v.get("vehicle")
        fs = v.get("failsafe") or {}
        cells = [
            f"<a href='#vehicle-{_esc(i)}'>vehicle {_esc(i)}</a>",
            _esc(v.get("outcome") or "did not fly"),
            _esc(v.get("reason") or ""),
            _esc(f"{fs.get('fault')}: {fs.get('detail')}" if fs else "-"),
            _esc(v.get("bound_violations", "-")),
            _esc(v.get("scenario_rows", "-")),
            _mm(v.get("rms_position_error_m")),
        ]
        out.append("<tr>" + "".join(f"<td class=l>{c}</td>" for c in cells) + "</tr>")
    return "".join(out) + "</table>"


def fleet_page(run_dir: Path, cfgs: list | None = None, tlogs: bool = True) -> str:
    """The page of a fleet's directory; `cfgs`: the vehicles' Configs as flown (the fleet that just
    flew), else each is loaded from its summary and moved by its offset."""
    from bokeh.layouts import row
    from bokeh.models import Range1d

    doc = _summary(run_dir, "fleet.json") or {}
    vehicles = [v for v in doc.get("vehicles") or [] if isinstance(v, dict)]
    parts: list[tuple[int, Path, dict | None, Any, dict | None]] = []  # (i, its dir, summary, Config, columns)
    unreadable: dict[int, str] = {}  # a vehicle whose records do not read: said in its section, the others shown
    for v in vehicles:
        i = int(v.get("vehicle", len(parts)))
        vdir = vehicle_dir(run_dir, v)
        summary, cols = None, None
        try:
            summary = _summary(vdir) if (vdir / "summary.json").is_file() else None
            cols = read_columns(vdir / "flight.csv") if (vdir / "flight.csv").is_file() else None
        except UserError as exc:
            unreadable[i] = str(exc)
        parts.append((i, vdir, summary, vehicle_config(summary, i, cfgs), cols))
    times = [c["t"][np.isfinite(c["t"])] for *_x, c in parts if c is not None and c["t"].size]
    t0 = min((float(t.min()) for t in times if t.size), default=0.0)
    t1 = max((float(t.max()) for t in times if t.size), default=1.0)
    shared = Range1d(start=t0, end=t1 if t1 > t0 else t0 + 1.0)  # every time plot of the page: zoom one, all follow
    nav = " | ".join(
        ["<a href='#separation'>separation</a>", "<a href='#vehicles'>vehicles</a>", "<a href='#events'>events</a>"]
        + [f"<a href='#vehicle-{i}'>vehicle {i}</a>" for i, *_x in parts]
    )
    items: list = [_header(run_dir, doc, nav)]
    sep = read_separation(run_dir / "separation.csv")
    d_min = (doc.get("separation") or {}).get("d_min_m")
    tracks = [(i, c, cfg) for i, _d, _s, cfg, c in parts if c is not None and c["t"].size]
    if sep:
        items.append(separation_figure(sep, d_min, shared))
    else:
        items.append("<p>no separation.csv: no separation over time</p>")
    items.append(_vehicles_table(doc))
    if tracks:
        items.append(row(tracks_figure(tracks)))
    events = [e for i, _d, s, _c, _cols in parts for e in _events_of(i, s)]
    items.append("<h2 id=events>Events per vehicle</h2>")
    line = events_timeline(events)
    items.append(line if line is not None else "<p>no events recorded</p>")
    for i, vdir, summary, cfg, cols in parts:
        heading = f"<h2 id=vehicle-{i}>Vehicle {i}</h2>"
        if i in unreadable:
            items.append(heading + f"<p class=bad>{_esc(unreadable[i])}</p>")
            continue
        if cols is None:
            items.append(heading + f"<p>{_esc(vdir)}: no flight.csv (the vehicle did not fly)</p>")
            continue
        if cfg is None and summary:  # the config does not load: no bounds (its own would be unmoved)
            summary = {k: v for k, v in summary.items() if k != "config"}
        items += flight_items(vdir, summary, cfg, tlogs, heading=heading, x_range=shared, with_timeline=False)
    return _page(f"offboard report: {run_dir.name}", items)
