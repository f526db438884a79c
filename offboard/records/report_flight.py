"""`offboard report` of a flight's directory (flight.csv, with summary.json and a tlog when the
runner wrote them): Table 2 (summary.json's metrics, and `offboard.records.analysis`'s RMS figures
recomputed from the files), the events and the failsafe as a timeline (on the runner's wall clock
since its start: the clock of summary.json's `events`), and linked interactive plots on the
scenario's time t (s) of each axis (scenario ENU m) against its reference, the bounds (from the
run's config, when it still loads) and the simulator's ground truth when recorded, the errors, the
attitude, the thrust and the telemetry ages. flight_items is a flight's part of a page (a fleet's
page holds one per vehicle)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from offboard.records.report_html import (
    COLOURS,
    _esc,
    _figure,
    _has,
    _lines,
    _mm,
    _num,
    _page,
    _summary,
    _table,
    read_columns,
)

MAX_PLOTTED_ROWS = 20_000  # 200 s at 100 Hz; a longer flight's plots are decimated (the page stays ~10 MB)


def _walls(summary: dict | None, t: np.ndarray, cfg: Any = None) -> tuple[np.ndarray, np.ndarray] | None:
    """The run's bounds (lower, upper) per row: `cfg`'s, else its config's when it still loads; else None."""
    if cfg is None and (not summary or not summary.get("config")):
        return None
    try:
        from offboard.config import loading as config
        from offboard.records.metrics import walls_of

        if cfg is None:
            cfg = config.load(summary["config"], summary.get("preset"))  # type: ignore[index,union-attr]
        lower, upper = walls_of(t, cfg.bounds, cfg.corridor)
        return np.broadcast_to(lower, (t.size, 3)), np.broadcast_to(upper, (t.size, 3))
    except Exception:  # a moved or edited config: the plots go without the bounds
        return None


def flight_plots(cols: dict[str, np.ndarray], summary: dict | None, cfg: Any = None, x_range=None) -> list:
    """The linked time plots of one flight: each axis with its reference, bounds and truth, the
    errors, the attitude, the thrust and the telemetry ages (each when its columns hold values).
    `x_range`: a time range to share (a fleet's vehicles: zoom one, all follow)."""
    t = cols["t"]
    walls = _walls(summary, t, cfg)
    figs: list = []
    for i, axis in enumerate("xyz"):
        shared_x = figs[0].x_range if figs else x_range
        fig = _figure(f"{axis} against its reference", f"{axis} [m] (scenario ENU)", shared_x)
        series = [(axis, cols[axis], "solid"), (f"{axis}_d (reference)", cols.get(f"{axis}_d", t * np.nan), "dashed")]
        if _has(cols, f"{axis}_true"):
            series.append((f"{axis}_true (ground truth)", cols[f"{axis}_true"], "dotted"))
        if walls is not None:
            series += [("lower bound", walls[0][:, i], "dotdash"), ("upper bound", walls[1][:, i], "dotdash")]
        _lines(fig, t, series)
        figs.append(fig)
    shared = figs[0].x_range
    err = [(f"e_{a}", cols[a] - cols[f"{a}_d"], "solid") for a in "xyz" if _has(cols, a, f"{a}_d")]
    if err:
        norm = np.sqrt(sum(e[1] ** 2 for e in err))
        fig = _figure("position error p - p_ref (vs the estimate)", "[m]", shared)
        _lines(fig, t, [*err, ("|e|", norm, "solid")])
        figs.append(fig)
    if _has(cols, "x_true", "x_d"):
        fig = _figure("true tracking error p_true - p_ref (ground truth)", "[m]", shared)
        _lines(fig, t, [(f"e_{a} true", cols[f"{a}_true"] - cols[f"{a}_d"], "solid") for a in "xyz"])
        figs.append(fig)
    groups = [
        ("attitude (ZYX Euler, body FLU in ENU)", "[rad]", ("roll", "pitch", "psi", "psi_d")),
        ("thrust U1", "[N]", ("U1",)),
        ("normalized thrust sent, hover thrust learnt", "[0..1]", ("thrust_norm", "hover_thrust_hat")),
        ("telemetry age", "[s]", ("age_position_s", "age_attitude_s", "age_s")),
        ("compute time per cycle", "[s]", ("compute_s",)),
    ]
    for title, unit, names in groups:
        present = [n for n in names if _has(cols, n)]
        if present:
            fig = _figure(title, unit, shared)
            _lines(fig, t, [(n, cols[n], "dashed" if n.endswith("_d") else "solid") for n in present])
            figs.append(fig)
    return figs


def _colour(kinds: list[str], kind: str) -> str:
    """An event kind's colour; a failsafe's instants red (drawn as crosses)."""
    return "#b00" if kind == "FAILSAFE" else COLOURS[kinds.index(kind) % len(COLOURS)]


def timeline(summary: dict):
    """The events (and the failsafe's instants) on the runner's wall clock since its start."""
    from bokeh.models import ColumnDataSource, FactorRange, HoverTool
    from bokeh.plotting import figure

    events = [e for e in summary.get("events") or [] if isinstance(e, dict) and "t_s" in e]
    fs = summary.get("failsafe") or {}
    for key in ("last_good_s", "detected_s", "action_s"):
        if isinstance(fs.get(key), (int, float)):
            events.append({"t_s": fs[key], "kind": "FAILSAFE", "text": f"{fs.get('fault')}: {key}: {fs.get('detail')}"})
    if not events:
        return None
    kinds = list(dict.fromkeys(str(e["kind"]) for e in events))
    src = ColumnDataSource(
        {
            "t": [float(e["t_s"]) for e in events],
            "kind": [str(e["kind"]) for e in events],
            "text": [str(e["text"]) for e in events],
            "colour": [_colour(kinds, str(e["kind"])) for e in events],
            "marker": ["x" if e["kind"] == "FAILSAFE" else "diamond" for e in events],
        }
    )
    fig = figure(
        title="events and failsafes (runner's wall clock since its start)",
        y_range=FactorRange(factors=kinds[::-1]),
        height=max(160, 28 * len(kinds) + 80),
        sizing_mode="stretch_width",
        x_axis_label="t [s] (runner)",
        tools="pan,box_zoom,wheel_zoom,reset,save",
    )
    fig.scatter("t", "kind", source=src, size=11, color="colour", marker="marker", line_width=2)
    fig.add_tools(HoverTool(tooltips=[("t", "@t{0.000} s"), ("kind", "@kind"), ("", "@text")]))
    return fig


def table2_html(summary: dict | None, analysed: dict | str) -> str:
    out = ["<h2>Table 2</h2>"]
    m = (summary or {}).get("metrics")
    if m:
        vec = lambda k: ", ".join(_mm(v) for v in (m.get(k) or [None] * 3))  # noqa: E731
        rows = [
            ["max steady-state error x, y, z [mm]", vec("steady_state_error_m")],
            ["max |x|, |y|, |z| [mm]", vec("max_abs_position_m")],
            ["RMS position error t >= 10 s [mm]", _mm(m.get("rms_position_error_m"))],
            ["steady-state yaw error [mrad]", _mm(m.get("steady_state_yaw_error_rad"))],
            ["settling time [s]", _num(m.get("settling_time_s"))],
            ["bound violation", "yes" if m.get("bound_violation") else "no"],
        ]
        out.append(_table(["metric (summary.json)", "flight"], rows))
    elif summary is not None:
        out.append("<p>no scenario flown: no Table 2 metrics in summary.json</p>")
    if isinstance(analysed, str):
        out.append(f"<p>recomputed from the files: {_esc(analysed)}</p>")
    else:
        rows = [["vs the estimate", "rms_vs_estimate"]]
        if "truth_source" in analysed:
            rows += [["vs the ground truth", "rms_vs_truth"], ["the estimate's own error", "estimate_error_rms"]]
        body = [[label, _mm(analysed[k + "_m"]), *(_mm(v) for v in analysed[k + "_axes_m"])] for label, k in rows]
        truth = analysed.get("truth_source", "none recorded")
        out.append(
            f"<p>recomputed from the files (offboard analyze): {analysed['rows']} rows at t >= 10 s; "
            f"truth: {_esc(truth)}</p>"
        )
        out.append(_table(["RMS over t >= 10 s [mm]", "|e|", "x", "y", "z"], body))
    return "".join(out)


def _header(run_dir: Path, summary: dict | None, heading: str | None = None) -> str:
    out = [heading or f"<h1>Flight report: {_esc(run_dir.resolve().name)}</h1>"]
    if summary is None:
        return out[0] + "<p>no summary.json (a recorded flight without the runner's summary)</p>"
    keys = ("command", "config", "preset", "autopilot", "pacing", "baseline", "rate_hz", "duration_s", "exit_code")
    out.append(_table(["", *keys], [["run", *(summary.get(k, "-") for k in keys)]]))
    outcome = summary.get("outcome")
    cls = "" if outcome == "completed" else " class=bad"
    out.append(f"<p{cls}>outcome: {_esc(outcome)}: {_esc(summary.get('reason') or '')}</p>")
    fs = summary.get("failsafe")
    if fs:
        h = 2 if heading is None else 3
        out.append(f"<h{h}>Failsafe</h{h}>" + _table(list(fs), [list(fs.values())], left=len(fs)))
    return "".join(out)


def truth_from_tlog(run_dir: Path, cols: dict[str, np.ndarray]) -> str | None:
    """A record without the truth columns (a native flight, a trimmed one): the simulator's truth
    from its tlog (second-link.tlog, else flight.tlog), put on the record's scenario rows the way
    `offboard analyze` does, as x_true, y_true, z_true; returns the tlog's name, or None."""
    from offboard.records.analysis import AnalysisError, align_truth, read_flight_csv, read_link
    from offboard.records.metrics import RMS_FROM_S

    for path in (run_dir / "second-link.tlog", run_dir / "flight.tlog"):
        if not path.is_file():
            continue
        try:
            link = read_link(path)
            if link.truth_type is None:
                continue
            table = read_flight_csv(run_dir / "flight.csv")
            truth = align_truth(table, link, RMS_FROM_S).truth_enu_m
        except AnalysisError:
            return None
        for i, axis in enumerate("xyz"):
            cols[f"{axis}_true"] = np.interp(cols["t"], table.t_s, truth[:, i], left=np.nan, right=np.nan)
        return path.name
    return None


def figures_of(run_dir: Path, summary: dict | None, tlogs: bool) -> dict | str:
    """`offboard analyze`'s figures (the truth from the tlogs); without `tlogs`, or with no tlog
    holding the truth, summary.json's truth figures (from flight.csv's truth columns). An
    AnalysisError's text when the files hold none (no scenario rows)."""
    from offboard.records.analysis import AnalysisError, analyze, analyze_inputs, read_flight_csv

    try:
        out = analyze_inputs(run_dir) if tlogs else analyze(read_flight_csv(run_dir / "flight.csv"), None)
    except AnalysisError as exc:
        return str(exc)
    truth = (summary or {}).get("truth")
    if truth and "truth_source" not in out:  # no tlog with the truth: flight.csv's truth columns
        out["truth_source"] = f"x_true, y_true, z_true in flight.csv, on {truth['truth_rows']} rows"
        out.update({k: truth[k] for k in TRUTH_KEYS})
    return out


TRUTH_KEYS = ("rms_vs_truth_m", "rms_vs_truth_axes_m", "estimate_error_rms_m", "estimate_error_rms_axes_m")


def flight_page(run_dir: Path, cfg: Any = None, tlogs: bool = True) -> str:
    return _page(f"offboard report: {run_dir.name}", flight_items(run_dir, _summary(run_dir), cfg, tlogs))


def flight_items(
    run_dir: Path,
    summary: dict | None,
    cfg: Any = None,
    tlogs: bool = True,
    heading: str | None = None,
    x_range=None,
    with_timeline: bool = True,
) -> list:
    """One flight's part of a page (HTML strings and bokeh models): its header (`heading`, else
    the page's title), Table 2, its events (a timeline, or with_timeline False only the text) and
    its plots (their time axis shared with `x_range` when given)."""
    cols = read_columns(run_dir / "flight.csv")
    truth_tlog = None
    if tlogs and not _has(cols, "x_true") and cols["t"].size:
        truth_tlog = truth_from_tlog(run_dir, cols)
    analysed = figures_of(run_dir, summary, tlogs)
    table2 = table2_html(summary, analysed)
    if heading is not None:  # a part of a page (a fleet's vehicle): its headings one level down
        table2 = table2.replace("<h2>", "<h3>").replace("</h2>", "</h3>")
    items: list = [_header(run_dir, summary, heading) + table2]
    line = timeline(summary) if summary and with_timeline else None
    if line is not None:
        items.append(line)
    if summary and summary.get("events"):
        events = [[_num(e.get("t_s")), e.get("kind"), e.get("text")] for e in summary.get("events") or []]
        items.append(
            "<details><summary>events as text</summary>" + _table(["t [s]", "kind", "text"], events, 0) + "</details>"
        )
    if cols["t"].size:
        also = f"; the ground truth from {truth_tlog}, aligned as offboard analyze does" if truth_tlog else ""
        stride = -(-cols["t"].size // MAX_PLOTTED_ROWS)  # a long flight: every stride-th row is drawn
        if stride > 1:
            also += f"; every {stride}th row drawn (at most {MAX_PLOTTED_ROWS} a plot; the figures use them all)"
        items.append(
            f"<h2>The flight</h2><p>{cols['t'].size} cycles; the plots share the time axis (zoom one, all follow)"
            f"{also}</p>"
            if heading is None
            else f"<p>{cols['t'].size} cycles{also}</p>"
        )
        items += flight_plots({k: v[::stride] for k, v in cols.items()}, summary, cfg, x_range)
    else:
        items.append("<p>flight.csv holds no rows</p>")
    return items
