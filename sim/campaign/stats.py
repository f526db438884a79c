"""Percentiles and confidence intervals over a campaign's flights.

Tails are read toward "worse": for most metrics larger is worse; for a wall distance smaller is
(TOWARD_SMALLER), so its tail95 is the distance 95 % of the flights stay beyond. Means get a
percentile-bootstrap 95 % interval (a fixed resampling seed: the same table gives the same
interval), rates a Wilson score interval (exact enough at 0 or N events, where the normal one is
not).
"""

from __future__ import annotations

import math

import numpy as np

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
Z95 = 1.959963984540054


def tails(x: np.ndarray, toward_smaller: bool = False) -> dict:
    """{"n", "p50", "tail95", "tail99", "worst"} of the finite values (None when there are none)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "p50": None, "tail95": None, "tail99": None, "worst": None}
    q = (50.0, 5.0, 1.0) if toward_smaller else (50.0, 95.0, 99.0)
    p50, t95, t99 = (float(v) for v in np.percentile(x, q))
    worst = float(x.min() if toward_smaller else x.max())
    return {"n": int(x.size), "p50": p50, "tail95": t95, "tail99": t99, "worst": worst}


def mean_ci(x: np.ndarray) -> dict:
    """{"n", "mean", "ci95": [lo, hi]} of the finite values (a bootstrap of the mean)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "mean": None, "ci95": [None, None]}
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = x[rng.integers(0, x.size, size=(BOOTSTRAP_RESAMPLES, x.size))].mean(axis=1)
    lo, hi = np.percentile(means, (2.5, 97.5))
    return {"n": int(x.size), "mean": float(x.mean()), "ci95": [float(lo), float(hi)]}


def rate_ci(events: int, n: int) -> dict:
    """{"events", "n", "rate", "ci95": [lo, hi]}: Wilson score interval of events / n."""
    if n == 0:
        return {"events": 0, "n": 0, "rate": None, "ci95": [None, None]}
    p = events / n
    z2 = Z95 * Z95
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return {"events": int(events), "n": int(n), "rate": p, "ci95": [max(0.0, centre - half), min(1.0, centre + half)]}
