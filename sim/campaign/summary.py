"""The campaign's JSON summary and its printed report (counts, tails, Table 2 with confidence
intervals, the worst flights with their commands, the sweep's ranking, the timing)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from offboard.command.output_paths import write_atomic
from offboard.control.outer_loop import Method
from sim.campaign.edges import age_text, by_age, by_parameter, edges_text
from sim.campaign.report import _jsonable, group_summary, sweep_labels, vary_columns
from sim.campaign.run import CampaignResult
from sim.campaign.sweep import OBJECTIVES

METHOD_LABELS = {
    Method.ADAPTIVE: "Method 1 (adaptive)",
    Method.NON_ADAPTIVE: "Method 2 (non-adaptive)",
    Method.PD: "Method 3 (PD)",
}


def plant_steps(result: CampaignResult) -> float:
    """Plant steps flown (each flight's own length, to where it ended)."""
    total = 0.0
    for g in result.groups:
        for f, ended in zip(g.flights, g.metrics["ended_at_s"]):
            flown = f.cfg.duration_s if ended != ended else min(float(ended), f.cfg.duration_s)
            total += flown * f.cfg.rates.plant_hz
    return total


def summary_doc(result: CampaignResult, worst: dict[int, list[dict]], ranking: list[dict] | None, timing: dict) -> dict:
    spec = result.spec
    return _jsonable(
        {
            "config": spec.config_path,
            "preset": result.base.preset,
            "seed": spec.seed,
            "flights_per_set": spec.n,
            "methods": [m.value for m in spec.methods],
            "vary": [v.text + "=" + _dist_text(v) for v in spec.varies],
            "set": spec.base_set,
            "link": spec.base_link,
            "sweep": [s.text + "=" + _dist_text(s) for s in result.sweeps],
            "engine": result.engine,
            "ran_on": result.ran_on,
            "timing": timing,
            "groups": [
                {
                    **group_summary(g),
                    "gains": dict(zip(sweep_labels(result), g.gain_set.values)),
                    "worst": worst.get(g.index, []),
                    "failures_by_parameter": by_parameter(g, vary_columns(result)),
                    "by_age": by_age(g, vary_columns(result), 1.0 / result.base.rates.outer_hz),
                }
                for g in result.groups
            ],  # fmt: skip
            "ranking": ranking,
        }
    )


def _dist_text(v) -> str:
    return v.dist_text or repr(v.dist)


def write_summary(doc: dict, out_dir: Path) -> Path:
    path = out_dir / "summary.json"
    write_atomic(path, json.dumps(doc, indent=2))
    return path


def _fmt(v, k: float = 1.0, digits: int = 3) -> str:
    return "-" if v is None else f"{k * v:.{digits}f}"


def _table(head: tuple[str, ...], rows: Sequence[tuple[str, ...]]) -> list[str]:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    line = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    return [line(head), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *(line(r) for r in rows)]


def tails_text(group: dict) -> list[str]:
    rows = []
    for t in group["tails"].values():
        rows.append((t["label"], str(t["n"]), _fmt(t["p50"]), _fmt(t["tail95"]), _fmt(t["tail99"]), _fmt(t["worst"])))
    return _table(("metric", "n", "p50", "tail 95 %", "tail 99 %", "worst"), rows)


def _ci(d: dict, k: float, digits: int) -> str:
    if d["mean"] is None:
        return "-"
    lo, hi = d["ci95"]
    return f"{k * d['mean']:.{digits}f} [{k * lo:.{digits}f}, {k * hi:.{digits}f}]"


def table2_text(groups: list[dict]) -> list[str]:
    """Table 2 over the envelope: violations as count and Wilson 95 % interval of the rate,
    the rest as mean [bootstrap 95 % interval] over the flights that did not diverge."""
    rows = []
    for g in groups:
        t = g["table2"]
        bv = t["bound_violation"]
        viol = f"{bv['events']}/{bv['n']} [{100 * bv['ci95'][0]:.1f}, {100 * bv['ci95'][1]:.1f}] %"
        sse = ", ".join(_ci(t[f"abs_sse_{a}_m"], 1e3, 2) for a in "xyz")
        label = METHOD_LABELS[Method(g["method"])] + (f" set {g['gain_set']}" if g["gain_set"] else "")
        rows.append((label, viol, sse, _ci(t["settling_time_s"], 1.0, 2), _ci(t["rms_m"], 1e3, 2)))
    head = ("Method", "Bound violations [95 % CI]", "|sse| x, y, z mm", "Settling s", "RMS mm")
    return _table(head, rows)


def ranking_text(ranking: list[dict], objective: str) -> list[str]:
    desc, _ = OBJECTIVES[objective]
    rows = []
    for r in ranking:
        vals = ", ".join(f"{k}={v:.6g}" for k, v in r["values"].items())
        obj = "-" if r["objective"] is None else f"{r['objective']:.6g}"
        rows.append((str(r["rank"]), r["method"], vals, str(r["violations"]), str(r["failsafes"]), obj))
    head = ("rank", "method", "gain set", "violations", "failsafes", objective)
    return [f"sweep ranked by {objective}: {desc}; sets with violations or divergences rank last", *_table(head, rows)]


def report_text(doc: dict) -> str:
    out = [
        f"campaign [{doc['preset']}] {Path(doc['config']).name}, seed {doc['seed']}: {doc['flights_per_set']} flights"
        f" x {len(doc['groups'])} (gain set, method)",
    ]
    for g in doc["groups"]:
        c = g["counts"]
        gains = ", ".join(f"{k}={v:.6g}" for k, v in g["gains"].items())
        out += [
            "",
            f"{METHOD_LABELS[Method(g['method'])]}{' ' + gains if gains else ''}: {g['flights']} flights, "
            f"{c['bound_violations']} bound violations, {c['divergences']} divergences, {c['failsafes']} failsafes",
            *tails_text(g),
        ]
        bad = c["bound_violations"] + c["divergences"] + c["failsafes"]
        if bad and g["failures_by_parameter"]:
            out += [
                "  failed flights (violation, divergence or failsafe) per bin of the drawn values, most uneven first:"
            ]
            out += edges_text(g["failures_by_parameter"])
        if g.get("by_age"):
            out += ["  per bin of the telemetry latency (the sample's age where the law uses it, in outer periods):"]
            out += ["  " + line for line in age_text(g["by_age"])]
        for w in g["worst"]:
            why = f": {w['reason']}" if w["reason"] else f" (RMS {_fmt(w['rms_m'], 1e3)} mm)"
            out += [
                f"  worst: flight {w['flight']}, {w['category']}{why}; {w['record'] or '(its record not written)'}",
                f"    {w['command']}",
            ]
    out += ["", "Table 2 over the envelope (mean [95 % CI] over the flights that did not diverge):"]
    out += table2_text(doc["groups"])
    if doc.get("ranking"):
        out += ["", *ranking_text(doc["ranking"], doc["timing"]["objective"])]
    t = doc["timing"]
    out += [
        "",
        f"timing: {int(t['flights'])} flights with the {doc['engine']} engine on {doc['ran_on']}:"
        f" plan {t['plan_s']:.1f} s,"
        f" flying {t['fly_s']:.1f} s ({t['flights'] / max(t['fly_s'], 1e-9):.1f} flights/s, "
        f"{t['plant_steps_per_s']:,.0f} plant steps/s), report {t['report_s']:.1f} s, total {t['total_s']:.1f} s",
    ]
    return "\n".join(out)
