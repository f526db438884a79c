"""Table 2's metrics (offboard.records.metrics.table2) over a whole BatchRecord at once, plus what a
campaign also wants: the least distance to each wall, the largest tilt, the steady-state norm.

The same definitions as table2, flight by flight (tests/test_campaign.py holds them to it): the
steady window is the last STEADY_WINDOW_S of each flight's own rows, RMS over t >= RMS_FROM_S,
settling the first time after which ||e|| stays below SETTLING_THRESHOLD_M; a diverged flight
has no steady state (NaN) and reaching a bound counts as a violation.
"""

from __future__ import annotations

import numpy as np

from offboard.records.metrics import RMS_FROM_S, SETTLING_THRESHOLD_M, STEADY_WINDOW_S
from sim.batch import BatchRecord

AXES = "xyz"
WALLS = tuple(f"{a}_{side}" for a in AXES for side in ("lower", "upper"))

# the per-flight metric columns, in the table's order
COLUMNS = (
    "diverged",
    "failsafe",
    "ended_at_s",
    "bound_violation",
    "bound_violation_m",
    *(f"max_abs_{a}_m" for a in AXES),
    *(f"wall_distance_{w}_m" for w in WALLS),
    *(f"sse_{a}_m" for a in AXES),
    "sse_norm_m",
    "sse_yaw_rad",
    "settling_time_s",
    "rms_m",
    "max_tilt_deg",
)


def _signed_max(e: np.ndarray, window: np.ndarray) -> np.ndarray:
    """(n, rows) -> (n,): the signed value of largest magnitude over each flight's window (NaN if
    none), as offboard.records.metrics._signed_max."""
    ok = window & np.isfinite(e)
    mag = np.where(ok, np.abs(e), -1.0)
    j = np.argmax(mag, axis=1)
    out = np.take_along_axis(e, j[:, None], axis=1)[:, 0]
    return np.where(ok.any(axis=1), out, np.nan)


def _settling(t: np.ndarray, norm: np.ndarray, valid: np.ndarray, rows: np.ndarray) -> np.ndarray:
    outside = valid & (norm >= SETTLING_THRESHOLD_M)
    n_rows = t.shape[1]
    last = np.where(outside.any(axis=1), n_rows - 1 - np.argmax(outside[:, ::-1], axis=1), -1)
    nxt = np.minimum(last + 1, n_rows - 1)
    settled = np.take_along_axis(t, nxt[:, None], axis=1)[:, 0]
    out = np.where(last < 0, t[:, 0], settled)
    return np.where((last == rows - 1) | (rows == 0), np.nan, out)


def _rms(t: np.ndarray, norm: np.ndarray, valid: np.ndarray) -> np.ndarray:
    late = valid & (t >= RMS_FROM_S)
    count = late.sum(axis=1)
    total = np.where(late, norm**2, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt(total / np.maximum(count, 1)), np.nan)


def _tilt_deg(batch: BatchRecord, valid: np.ndarray) -> np.ndarray:
    """Largest angle between the body's up axis and the world's: acos(cos roll cos pitch)."""
    c = np.cos(batch.column("roll")) * np.cos(batch.column("pitch"))
    tilt = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    tilt = np.where(valid & np.isfinite(tilt), tilt, -np.inf)
    return np.where(np.isfinite(tilt.max(axis=1)), tilt.max(axis=1), np.nan)


def _nanmax(x: np.ndarray, valid: np.ndarray, axis: int) -> np.ndarray:
    m = np.where(valid & np.isfinite(x), x, -np.inf).max(axis=axis)
    return np.where(np.isfinite(m), m, np.nan)


def flight_metrics(batch: BatchRecord, lower_m: np.ndarray, upper_m: np.ndarray) -> dict[str, np.ndarray]:
    """{column: (n_flights,) array} of COLUMNS; lower_m, upper_m: each flight's walls, (n_flights,
    3) fixed bounds or (n_flights, n_rows, 3) at each row's time (a moving corridor, walls_of).
    Booleans as bool arrays, undefined values NaN."""
    n, n_rows, _ = batch.values.shape
    rows = batch.rows_flown
    valid = np.arange(n_rows)[None, :] < rows[:, None]
    t = batch.column("t")
    pos = np.stack([batch.column(a) for a in AXES], axis=2)  # (n, rows, 3)
    e = pos - np.stack([batch.column(f"{a}_d") for a in AXES], axis=2)
    e_yaw = (batch.column("psi") - batch.column("psi_d") + np.pi) % (2 * np.pi) - np.pi
    norm = np.linalg.norm(e, axis=2)
    lo, hi = (lower_m, upper_m) if lower_m.ndim == 3 else (lower_m[:, None, :], upper_m[:, None, :])
    v3 = valid[:, :, None]
    worst = _nanmax(np.maximum(pos - hi, lo - pos), v3, axis=1).max(axis=1, initial=-np.inf)
    worst = np.where(rows > 0, worst, 0.0)
    diverged = batch.diverged.astype(bool)
    failsafe = np.zeros(n, bool) if batch.failsafe is None else batch.failsafe.astype(bool)
    end = np.take_along_axis(t, np.maximum(rows - 1, 0)[:, None], axis=1)[:, 0]
    window = valid & (t >= (end - STEADY_WINDOW_S)[:, None])
    out: dict[str, np.ndarray] = {
        "diverged": diverged,
        "failsafe": failsafe,
        "ended_at_s": batch.diverged_at_s.astype(float),
        "bound_violation": np.where(diverged, worst >= 0.0, worst > 0.0),
        "bound_violation_m": np.maximum(0.0, worst),
    }
    max_abs = _nanmax(np.abs(pos), v3, axis=1)
    least_lo, least_hi = -_nanmax(lo - pos, v3, axis=1), -_nanmax(pos - hi, v3, axis=1)  # to each wall
    for i, a in enumerate(AXES):
        out[f"max_abs_{a}_m"] = max_abs[:, i]
        out[f"wall_distance_{a}_lower_m"] = least_lo[:, i]
        out[f"wall_distance_{a}_upper_m"] = least_hi[:, i]
    steady = {f"sse_{a}_m": _signed_max(e[:, :, i], window) for i, a in enumerate(AXES)}
    steady["sse_norm_m"] = _nanmax(norm, window, axis=1)
    steady["sse_yaw_rad"] = _signed_max(e_yaw, window)
    steady["settling_time_s"] = _settling(t, norm, valid, rows)
    steady["rms_m"] = _rms(t, norm, valid)
    for k, v in steady.items():  # a diverged flight has no steady state
        out[k] = np.where(diverged, np.nan, v)
    out["max_tilt_deg"] = _tilt_deg(batch, valid)
    return {k: out[k] for k in COLUMNS}


def walls_of(cfgs, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each flight's walls: (n, 3) fixed bounds, or (n, rows, 3) at each row's time t (n, rows)
    when a config has a moving corridor (its `corridor.walls_at(t_s)`, as offboard.records.metrics
    does for table2)."""
    lower = np.array([c.bounds.lower_m for c in cfgs], dtype=float).reshape(-1, 3)
    upper = np.array([c.bounds.upper_m for c in cfgs], dtype=float).reshape(-1, 3)
    corridors = [getattr(c, "corridor", None) for c in cfgs]
    if all(c is None for c in corridors):
        return lower, upper
    lo = np.repeat(lower[:, None, :], t.shape[1], axis=1)
    hi = np.repeat(upper[:, None, :], t.shape[1], axis=1)
    for i, corridor in enumerate(corridors):
        if corridor is None:
            continue
        for k in np.nonzero(np.isfinite(t[i]))[0]:
            w = corridor.walls_at(float(t[i, k]))
            lo[i, k], hi[i, k] = w.lower_m, w.upper_m
    return lo, hi
