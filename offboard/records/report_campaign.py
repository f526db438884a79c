"""`offboard report` of a campaign's directory (`offboard campaign --out`: summary.json with
`groups`, the flights table, worst/): the campaign, Table 2 over the envelope, the tails of every
per-flight metric the summary holds (errors, settling, the least distance to each wall, tilt), the
distributions of the per-flight metrics (from the flights table) and the drawn values against the
RMS error, the failures per bin of each drawn value and per bin of the telemetry latency, the
sweep's ranking, and the worst flights: a table linking to each one's plots (x, y, z against its
reference and its bounds, the error norm), each at #worst-<its record's name>.

Units: the tables and plots say theirs (mm for errors and distances, s, deg); the records' frame
is the scenario's ENU (m).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from offboard.records.report_html import (
    COLOURS,
    _esc,
    _figure,
    _lines,
    _mm,
    _num,
    _page,
    _summary,
    _table,
    legend_above,
    read_columns,
)

# (flights-table column, title, factor, unit) of the histograms; "least_wall_distance_m" is the
# smallest of a flight's six wall_distance_* columns (its margin to the bounds)
DISTRIBUTIONS = (
    ("rms_m", "RMS position error t >= 10 s", 1e3, "mm"),
    ("sse_norm_m", "max |error| in the steady window", 1e3, "mm"),
    ("least_wall_distance_m", "margin to the bounds (least distance to a wall)", 1e3, "mm"),
    ("settling_time_s", "settling time", 1.0, "s"),
    ("max_tilt_deg", "max tilt", 1.0, "deg"),
    ("bound_violation_m", "bound violation depth", 1e3, "mm"),
)
WALL_COLUMNS = tuple(f"wall_distance_{a}_{side}_m" for a in "xyz" for side in ("lower", "upper"))
MAX_WORST_ROWS = 5_000  # a worst flight's plots draw at most this many rows each


def read_flights_table(run_dir: Path) -> dict[str, list] | None:
    """The campaign's per-flight table (flights.parquet with pyarrow, or flights.csv); None if absent."""
    parquet, text = run_dir / "flights.parquet", run_dir / "flights.csv"
    try:
        if parquet.is_file():
            import pyarrow.parquet as pq

            return pq.read_table(parquet).to_pydict()
        if text.is_file():
            with open(text, newline="") as fh:
                rows = list(csv.DictReader(fh))
            return {k: [r[k] for r in rows] for k in (rows[0] if rows else {})}
    except Exception:  # an unreadable table: the page goes without the distributions
        return None
    return None


def _floats(values: list) -> np.ndarray:
    out = []
    for v in values:
        try:
            out.append(float(v))
        except (TypeError, ValueError):
            out.append(math.nan)
    return np.array(out, dtype=float)


def _truthy(values: list) -> np.ndarray:
    return np.array([v is True or str(v).lower() in ("true", "1") for v in values], dtype=bool)


def _group_labels(table: dict[str, list]) -> list[str]:
    return [f"{m} set {g}" for m, g in zip(table.get("method", []), table.get("gain_set", []))]


def _columns(table: dict[str, list]) -> dict[str, np.ndarray]:
    """The table's numeric columns, and the least wall distance per flight."""
    cols = {k: _floats(v) for k, v in table.items() if k not in ("method", "reason")}
    walls = [cols[c] for c in WALL_COLUMNS if c in cols]
    if walls:
        stacked = np.vstack(walls)
        least = np.where(np.isfinite(stacked), stacked, np.inf).min(axis=0)
        cols["least_wall_distance_m"] = np.where(np.isfinite(least), least, np.nan)
    return cols


def distributions(table: dict[str, list]) -> list:
    """A histogram per metric of DISTRIBUTIONS, one colour per (method, gain set)."""
    from bokeh.plotting import figure

    groups = _group_labels(table)
    labels = list(dict.fromkeys(groups))
    cols = _columns(table)
    figs = []
    for key, title, scale, unit in DISTRIBUTIONS:
        if key not in cols:
            continue
        values = cols[key] * scale
        finite = values[np.isfinite(values)]
        if finite.size == 0 or (key == "bound_violation_m" and not finite.any()):  # no flight crossed a bound
            continue
        edges = np.histogram_bin_edges(finite, bins=min(30, max(5, finite.size // 4)))
        fig = figure(title=f"{title} [{unit}]", height=260, width=440, x_axis_label=unit, y_axis_label="flights",
                     tools="pan,box_zoom,wheel_zoom,reset,save,hover")  # fmt: skip
        items = []
        for i, label in enumerate(labels):
            mine = values[[g == label for g in groups]]
            counts, _ = np.histogram(mine[np.isfinite(mine)], bins=edges)
            r = fig.quad(top=counts, bottom=0, left=edges[:-1], right=edges[1:], fill_alpha=0.45,
                         color=COLOURS[i % len(COLOURS)])  # fmt: skip
            items.append((label, r))
        legend_above(fig, items)
        figs.append(fig)
    return figs


def drawn_columns(doc: dict, table: dict[str, list]) -> list[str]:
    """The flights table's columns of the drawn values (--vary KEY=DIST: KEY, or KEY:scale)."""
    out = []
    for v in doc.get("vary") or []:
        key = str(v).split("=", 1)[0]
        for name in (key, key + ":scale"):
            if name in table:
                out.append(name)
                break
    return out


def drawn_scatter(doc: dict, table: dict[str, list]) -> list:
    """Each drawn value against the flight's margin to the bounds (its least distance to a wall,
    mm; negative: crossed; defined for a diverged flight too, unlike its RMS), one colour per
    (method, gain set), the failed flights (a bound crossed, diverged or a failsafe) marked, the
    wall at 0: where the envelope ends along each drawn value."""
    from bokeh.models import ColumnDataSource, HoverTool, Span  # type: ignore[attr-defined]
    from bokeh.plotting import figure

    groups = _group_labels(table)
    labels = list(dict.fromkeys(groups))
    cols = _columns(table)
    n = len(groups)
    failed = np.zeros(n, bool)
    for key in ("bound_violation", "diverged", "failsafe"):
        if key in table:
            failed |= _truthy(table[key])
    margin = cols.get("least_wall_distance_m", np.full(n, np.nan)) * 1e3
    rms = cols.get("rms_m", np.full(n, np.nan)) * 1e3
    flight = cols.get("flight", np.arange(n, dtype=float))
    figs = []
    for name in drawn_columns(doc, table):
        x = cols[name]
        fig = figure(title=f"margin to the bounds against {name}", height=260, width=440, x_axis_label=name,
                     y_axis_label="least distance to a wall [mm]",
                     tools="pan,box_zoom,wheel_zoom,reset,save")  # fmt: skip
        fig.add_layout(Span(location=0.0, dimension="width", line_color="#b00", line_dash="dashed", line_width=1))
        items = []

        def source(sel: np.ndarray, x: np.ndarray = x) -> ColumnDataSource:
            return ColumnDataSource({"x": x[sel], "margin": margin[sel], "rms": rms[sel], "flight": flight[sel]})

        shown = np.isfinite(margin) & np.isfinite(x)
        for i, label in enumerate(labels):
            sel = np.array([g == label for g in groups]) & shown
            r = fig.scatter("x", "margin", source=source(sel), size=6, alpha=0.7, color=COLOURS[i % len(COLOURS)])
            items.append((label, r))
        if (failed & shown).any():
            r = fig.scatter("x", "margin", source=source(failed & shown), size=11, marker="x", line_width=2,
                            color="#b00")  # fmt: skip
            items.append(("failed", r))
        fig.add_tools(HoverTool(tooltips=[("flight", "@flight{0}"), (name, "@x{0.0000}"),
                                          ("margin", "@margin{0.0} mm"), ("RMS", "@rms{0.000} mm")]))  # fmt: skip
        legend_above(fig, items)
        figs.append(fig)
    return figs


def _ci_text(d: dict, k: float, digits: int = 2) -> str:
    if not d or d.get("mean") is None:
        return "-"
    lo, hi = d["ci95"]
    return f"{k * d['mean']:.{digits}f} [{k * lo:.{digits}f}, {k * hi:.{digits}f}]"


def _label(g: dict) -> str:
    gains = ", ".join(f"{k}={v:.6g}" for k, v in (g.get("gains") or {}).items())
    return f"{g['method']} set {g['gain_set']}" + (f" ({gains})" if gains else "")


def table2_html(doc: dict) -> str:
    out = ["<h2 id=table2>Table 2 over the envelope</h2><p>mean [95 % CI] over the flights that did not diverge</p>"]
    rows = []
    for g in doc["groups"]:
        t, c = g.get("table2") or {}, g.get("counts") or {}
        bv = t.get("bound_violation") or {}
        viol = f"{bv.get('events')}/{bv.get('n')}" + (
            f" [{100 * bv['ci95'][0]:.1f}, {100 * bv['ci95'][1]:.1f}] %" if bv.get("ci95") else ""
        )
        sse = ", ".join(_ci_text(t.get(f"abs_sse_{a}_m") or {}, 1e3) for a in "xyz")
        settling, rms = _ci_text(t.get("settling_time_s") or {}, 1.0), _ci_text(t.get("rms_m") or {}, 1e3)
        rows.append([_label(g), g.get("flights"), viol, c.get("divergences"), c.get("failsafes"), sse, settling, rms])
    head = ["method", "flights", "bound violations [95 % CI]", "divergences", "failsafes", "|sse| x, y, z mm",
            "settling s", "RMS mm"]  # fmt: skip
    out.append(_table(head, rows))
    return "".join(out)


def tails_html(doc: dict) -> str:
    """Every metric's tails (the summary's `tails`: median, the means of the worst 5 % and 1 %,
    the worst), a table per (method, gain set), side by side while the page is wide enough."""
    groups = [g for g in doc["groups"] if g.get("tails")]
    if not groups:
        return ""
    out = [
        "<h2 id=tails>Tails of the per-flight metrics</h2><p>p50: the median; tail 95 % / 99 %: the mean of the "
        "worst 5 % / 1 % of the flights; worst: the worst flight (for the distances to a wall: the smallest)</p>"
        "<div class=cards>"
    ]
    for g in groups:
        rows = [[t.get("label", key), t.get("n", "-"), _num(t.get("p50")), _num(t.get("tail95")),
                 _num(t.get("tail99")), _num(t.get("worst"))] for key, t in g["tails"].items()]  # fmt: skip
        head = ["metric", "n", "p50", "tail 95 %", "tail 99 %", "worst"]
        out.append(f"<div class=card><p>{_esc(_label(g))}</p>" + _table(head, rows) + "</div>")
    return "".join(out) + "</div>"


def bins_html(doc: dict) -> str:
    out = ["<h2 id=bins>Failures per bin of the drawn values</h2>"]
    any_bins = False
    for g in doc["groups"]:
        for p in g.get("failures_by_parameter") or []:
            any_bins = True
            e = p["edges"]
            bins = [[f"{e[i]:.6g} .. {e[i + 1]:.6g}", n, f, "-" if r is None else f"{100 * r:.1f} %"]
                    for i, (n, f, r) in enumerate(zip(p["flights"], p["failed"], p["rate"]))]  # fmt: skip
            spread = p.get("spread")
            out.append(
                f"<div class=card><p>{_esc(_label(g))}: {_esc(p['parameter'])}<br>(spread of the rate "
                f"{_num(spread, 3)})</p>" + _table(["bin", "flights", "failed", "rate"], bins) + "</div>"
            )
    if not any_bins:
        out.append("<p>no drawn values (no --vary)</p>")
    else:
        out[1:] = ["<p>failed: a bound crossed, diverged or a failsafe; the most uneven parameter first</p>"
                   "<div class=cards>", *out[1:], "</div>"]  # fmt: skip
    ages = [(g, g["by_age"]) for g in doc["groups"] if g.get("by_age")]
    if ages:
        out.append(
            "<h2 id=latency>Per bin of the telemetry latency</h2><p>the drawn link.telemetry_latency_s in bins one "
            "outer period wide (a sample that many periods old where the law uses it); RMS over the flights that "
            "did not diverge</p>"
        )
        out.append("<div class=cards>")
        for g, a in ages:
            rows = [[f"{1e3 * r['from_s']:g} .. {1e3 * r['to_s']:g}", r["flights"], r["bound_violations"],
                     r["divergences"], r["failsafes"], _mm(r.get("rms_p50_m"), 2), _mm(r.get("rms_p95_m"), 2)]
                    for r in a["bins"]]  # fmt: skip
            head = ["latency ms", "flights", "bound violations", "diverged", "failsafes", "RMS p50 mm", "RMS p95 mm"]
            out.append(f"<div class=card><p>{_esc(_label(g))}</p>" + _table(head, rows) + "</div>")
        out.append("</div>")
    return "".join(out)


def ranking_html(doc: dict) -> str:
    ranking = doc.get("ranking")
    if not ranking:
        return ""
    objective = (doc.get("timing") or {}).get("objective", "objective")
    rows = [[r.get("rank"), r.get("method"), ", ".join(f"{k}={v:.6g}" for k, v in (r.get("values") or {}).items()),
             r.get("violations"), r.get("failsafes"), _num(r.get("objective"), 6)] for r in ranking]  # fmt: skip
    return (
        f"<h2 id=ranking>The sweep, ranked by {_esc(objective)}</h2>"
        "<p>sets with violations or divergences rank last</p>"
        + _table(["rank", "method", "gain set", "violations", "failsafes", str(objective)], rows, 3)
    )


def worst_id(g: dict, w: dict) -> str:
    """The anchor of a worst flight's plots: worst-<its record's name> (sim.campaign.report.worst_stem)."""
    return f"worst-set{g['gain_set']}-{g['method']}-flight{w['flight']}"


def _record_path(run_dir: Path, record: str | None) -> Path | None:
    """A worst flight's record: as the summary names it (relative to where the campaign ran), else
    beside the summary in worst/ (a moved or copied directory)."""
    if not record:
        return None
    for p in (Path(record), run_dir / "worst" / Path(record).name):
        if p.is_file():
            return p
    return None


def _flight_config(doc: dict, w: dict, cfgs: dict | None, key: str):
    """(the worst flight's Config, how its bounds were had) or (None, why not)."""
    if cfgs and key in cfgs:
        return cfgs[key], "its config as flown"
    from offboard.config import loading as config

    try:
        if "overrides" in w:
            return config.load(doc["config"], doc.get("preset"), overrides=w["overrides"]), "its config as flown"
        return config.load(doc["config"], doc.get("preset"), overrides=doc.get("set") or {}), (
            "the campaign's config and --set (this summary does not hold the drawn values)"
        )
    except Exception as exc:  # a moved or edited config: the plots go without the bounds
        return None, f"no bounds: {doc.get('config')} does not load from here ({str(exc).splitlines()[0]})"


def worst_plots(run_dir: Path, doc: dict, g: dict, w: dict, cfgs: dict | None) -> list:
    """The section of one worst flight: its heading (the anchor), what it was, the command that
    re-flies it, and x, y, z against its reference and its bounds, and the error norm."""
    from bokeh.layouts import gridplot

    from offboard.records.metrics import walls_of

    anchor = worst_id(g, w)
    why = f": {w['reason']}" if w.get("reason") else ""
    head = (
        f"<h3 id={anchor}>{_esc(_label(g))}, flight {_esc(w['flight'])}: {_esc(w.get('category'))}{_esc(why)}</h3>"
        f"<p>RMS {_mm(w.get('rms_m'))} mm, bound violation {_mm(w.get('bound_violation_m'))} mm; re-fly it: "
        f"<code>{_esc(w.get('command') or '-')}</code></p>"
    )
    path = _record_path(run_dir, w.get("record"))
    if path is None:
        return [head + f"<p>its record ({_esc(w.get('record') or 'not written')}) is not in the directory</p>"]
    try:
        cols = read_columns(path)
    except Exception as exc:
        return [head + f"<p>{_esc(path.name)}: {_esc(exc)}</p>"]
    stride = -(-max(cols["t"].size, 1) // MAX_WORST_ROWS)
    cols = {k: v[::stride] for k, v in cols.items()}
    t = cols["t"]
    cfg, source = _flight_config(doc, w, cfgs, anchor[len("worst-") :])
    walls = None
    if cfg is not None and t.size:
        lower, upper = walls_of(t, cfg.bounds, cfg.corridor)
        walls = np.broadcast_to(lower, (t.size, 3)), np.broadcast_to(upper, (t.size, 3))
    figs: list = []
    for i, axis in enumerate("xyz"):
        fig = _figure(f"{axis} against its reference", f"{axis} [m]", figs[0].x_range if figs else None)
        series = [(axis, cols[axis], "solid"), (f"{axis}_d", cols.get(f"{axis}_d", t * np.nan), "dashed")]
        if walls is not None:
            series += [("lower bound", walls[0][:, i], "dotdash"), ("upper bound", walls[1][:, i], "dotdash")]
        _lines(fig, t, series)
        figs.append(fig)
    if all(f"{a}_d" in cols for a in "xyz"):
        norm = np.sqrt(sum((cols[a] - cols[f"{a}_d"]) ** 2 for a in "xyz"))
        fig = _figure("|p - p_ref|", "[m]", figs[0].x_range)
        _lines(fig, t, [("|e|", norm, "solid")])
        figs.append(fig)
    for f in figs:
        f.height = 230
    note = f"<p>{_esc(path.name)}, {cols['t'].size} rows drawn; bounds: {_esc(source)}</p>"
    return [head + note, gridplot(figs, ncols=2, sizing_mode="stretch_width", merge_tools=True)]


def worst_html(doc: dict) -> str:
    rows = []
    for g in doc["groups"]:
        for w in g.get("worst") or []:
            link = f"<a href='#{worst_id(g, w)}'>plots</a>"
            command = f"<code>{_esc(w.get('command') or '')}</code>"
            rows.append(
                [_esc(_label(g)), _esc(w.get("flight")), _esc(w.get("category")), _esc(w.get("reason") or ""),
                 _mm(w.get("rms_m")), _mm(w.get("bound_violation_m")), link, command]
            )  # fmt: skip
    out = ["<h2 id=worst>The worst flights</h2>"]
    if not rows:
        return out[0] + "<p>none kept (--worst 0)</p>"
    head = ["method", "flight", "category", "reason", "RMS mm", "violation mm", "record", "re-fly it"]
    out.append("<table><tr>" + "".join(f"<th class=l>{h}</th>" for h in head) + "</tr>")
    out += ["<tr>" + "".join(f"<td class=l>{c}</td>" for c in r) + "</tr>" for r in rows]
    return "".join(out) + "</table>"


NAV = (
    ("table2", "Table 2"),
    ("tails", "tails"),
    ("distributions", "distributions"),
    ("bins", "failures per bin"),
    ("latency", "per latency"),
    ("ranking", "sweep"),
    ("worst", "worst flights"),
)


def _set_text(overrides: Any) -> str:
    """--set as SECTION.KEY=VALUE, ... ('-' without)."""
    if not isinstance(overrides, dict) or not overrides:
        return "-"
    return ", ".join(f"{s}.{k}={v}" for s, table in overrides.items() for k, v in (table or {}).items())


def campaign_page(run_dir: Path, cfgs: dict | None = None) -> str:
    """The page of a campaign's directory; `cfgs` ({worst record's name: Config}, from the
    campaign that just flew): the worst flights' bounds as flown, else their configs are loaded."""
    from bokeh.layouts import row

    doc = _summary(run_dir) or {}
    keys = ("config", "preset", "seed", "flights_per_set", "methods", "vary", "set", "sweep", "engine", "ran_on")
    values = [doc.get(k, "-") for k in keys]
    values[keys.index("set")] = _set_text(doc.get("set"))
    head = f"<h1>Campaign report: {_esc(run_dir.resolve().name)}</h1>" + _table(
        list(keys),
        [[", ".join(map(str, v)) if isinstance(v, list) else v for v in values]],
        len(keys),
    )
    sections = [table2_html(doc), tails_html(doc)]
    table = read_flights_table(run_dir)
    figs = (distributions(table) + drawn_scatter(doc, table)) if table else []
    rest = [bins_html(doc), ranking_html(doc)]
    present = {"table2", "distributions", "bins", "worst"}
    present |= {k for k, s in (("tails", sections[1]), ("ranking", rest[1])) if s}
    present |= {"latency"} if "id=latency" in rest[0] else set()
    nav = " | ".join(f"<a href='#{k}'>{label}</a>" for k, label in NAV if k in present)
    items: list = [head + f"<p>{nav}</p>" + "".join(sections)]
    items.append("<h2 id=distributions>Distributions of the per-flight metrics</h2>")
    if figs:
        items += [row(*figs[i : i + 3]) for i in range(0, len(figs), 3)]
    else:
        items.append("<p>no flights table (flights.parquet / flights.csv) in the directory</p>")
    items.append("".join(rest) + worst_html(doc))
    for g in doc.get("groups") or []:
        for w in g.get("worst") or []:
            items += worst_plots(run_dir, doc, g, w, cfgs)
    return _page(f"offboard report: {run_dir.name}", items)
