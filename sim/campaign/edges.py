"""Where the envelope ends: for each drawn parameter, the share of flights that failed (crossed a
bound, diverged or tripped a failsafe) in equal-width bins of its drawn value. A parameter whose
failures pile up at one end of its range is the one the envelope ends on; the bin where the rate
leaves zero is roughly where."""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.campaign.run import Group

BINS = 5


def failed(m: dict) -> np.ndarray:
    return m["bound_violation"] | m["diverged"] | m["failsafe"]


def by_parameter(g: Group, names: list[str], bins: int = BINS) -> list[dict]:
    """[{parameter, edges, flights, failed, rate}] per drawn value, sorted by how unevenly the
    failures spread over its bins (the largest spread in rate first)."""
    bad = failed(g.metrics)
    drawn = np.array([f.drawn for f in g.flights], dtype=float).reshape(len(g.flights), -1)
    out: list[dict[str, Any]] = []
    for j, name in enumerate(names):
        x = drawn[:, j]
        lo, hi = float(x.min()), float(x.max())
        if not hi > lo:
            continue
        edges = np.linspace(lo, hi, bins + 1)
        which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
        flights = np.bincount(which, minlength=bins)
        fails = np.bincount(which, weights=bad.astype(float), minlength=bins).astype(int)
        rate = np.where(flights > 0, fails / np.maximum(flights, 1), np.nan)
        out.append(
            {
                "parameter": name,
                "edges": [float(e) for e in edges],
                "flights": [int(v) for v in flights],
                "failed": [int(v) for v in fails],
                "rate": [float(v) for v in rate],
                "spread": float(np.nanmax(rate) - np.nanmin(rate)),
            }
        )
    out.sort(key=lambda d: -d["spread"])
    return out


def edges_text(rows: list[dict], top: int = 4) -> list[str]:
    lines = []
    for r in rows[:top]:
        cells = ", ".join(
            f"[{a:.4g}, {b:.4g}): {k}/{n}" for a, b, k, n in zip(r["edges"], r["edges"][1:], r["failed"], r["flights"])
        )
        lines.append(f"  {r['parameter']}: {cells}")
    return lines


AGE_KEY = "link.telemetry_latency_s"  # the drawn value binned by the telemetry's age


def by_age(g: Group, names: list[str], period_s: float) -> dict | None:
    """Per bin of the drawn telemetry latency one outer period wide (the law runs at the outer
    ticks and uses the newest sample that has arrived, so a latency in ((k-1) dt, k dt] is a
    sample k periods old where it is used): flights, bound violations, divergences, failsafes
    and the RMS error's median and 95th percentile (m) of the flights that did not diverge.
    None when the latency is not drawn."""
    if AGE_KEY not in names:
        return None
    j = names.index(AGE_KEY)
    x = np.array([f.drawn[j] for f in g.flights], dtype=float)
    m = g.metrics
    n_bins = max(1, int(np.ceil(float(x.max()) / period_s - 1e-9))) if len(x) else 1
    which = np.clip(np.ceil(x / period_s - 1e-9).astype(int) - 1, 0, n_bins - 1)
    rows = []
    for b in range(n_bins):
        sel = which == b
        rms = m["rms_m"][sel & ~m["diverged"]]
        rms = rms[np.isfinite(rms)]
        rows.append(
            {
                "from_s": b * period_s,
                "to_s": (b + 1) * period_s,
                "flights": int(sel.sum()),
                "bound_violations": int((m["bound_violation"] & sel).sum()),
                "divergences": int((m["diverged"] & sel).sum()),
                "failsafes": int((m["failsafe"] & sel).sum()),
                "rms_p50_m": float(np.percentile(rms, 50)) if len(rms) else None,
                "rms_p95_m": float(np.percentile(rms, 95)) if len(rms) else None,
            }
        )
    return {"parameter": AGE_KEY, "period_s": period_s, "bins": rows}


def age_text(doc: dict) -> list[str]:
    """The per-age table of by_age, one row per bin."""

    def mm(v) -> str:
        return "-" if v is None else f"{1e3 * v:.3g}"

    head = ("latency ms", "flights", "bound violations", "diverged", "failsafes", "RMS p50 / p95 mm")
    rows = [
        (
            f"{1e3 * r['from_s']:g} to {1e3 * r['to_s']:g}",
            str(r["flights"]),
            str(r["bound_violations"]),
            str(r["divergences"]),
            str(r["failsafes"]),
            f"{mm(r['rms_p50_m'])} / {mm(r['rms_p95_m'])}",
        )
        for r in doc["bins"]
    ]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    line = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    return [line(head), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *(line(r) for r in rows)]
