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
