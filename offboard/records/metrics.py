"""The metrics of the paper's Table 2, computed from a flight record (e = actual - desired).

- bound violation and the maximum |x|, |y|, |z|
- steady-state error per axis: the signed value of largest magnitude over the last 10 s, and the
  same for the wrapped yaw error
- settling time: the first time after which ||e_pos|| stays below 0.075 m (5 % of 1.5 m)
- RMS of ||e_pos|| over t >= 10 s
"""

from __future__ import annotations

import numpy as np

from offboard.control.barrier import PositionBounds
from offboard.control.corridor import Corridor

SETTLING_THRESHOLD_M = 0.075
STEADY_WINDOW_S = 10.0
RMS_FROM_S = 10.0


def _signed_max(e: np.ndarray) -> float | None:
    e = e[np.isfinite(e)]
    if e.size == 0:
        return None
    return float(e[np.argmax(np.abs(e))])


def walls_of(t: np.ndarray, bounds: PositionBounds, corridor: Corridor | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) per row of times t, shape (n, 3): the fixed bounds, or a moving corridor's
    walls at each row's time (scenario s)."""
    if corridor is None:
        return np.array(bounds.lower_m)[None, :], np.array(bounds.upper_m)[None, :]
    walls = [corridor.walls_at(float(ts)) for ts in t]
    return np.array([w.lower_m for w in walls]).reshape(-1, 3), np.array([w.upper_m for w in walls]).reshape(-1, 3)


def table2(record, bounds: PositionBounds, diverged: bool = False, corridor: Corridor | None = None) -> dict:
    """Metrics of one run as a dict with the keys of `offboard compare --json`.

    A diverged run has no steady state: its steady-state errors, settling time and RMS are None;
    its maximum position and bound violation include the state that ended it. With a moving
    corridor the bound violation is against its walls at each row's time."""
    t = record.column("t")
    pos = np.stack([record.column(c) for c in ("x", "y", "z")], axis=1)
    ref = np.stack([record.column(c) for c in ("x_d", "y_d", "z_d")], axis=1)
    e = pos - ref
    e_yaw = (record.column("psi") - record.column("psi_d") + np.pi) % (2 * np.pi) - np.pi
    norm = np.linalg.norm(e, axis=1)
    lower, upper = walls_of(t, bounds, corridor)
    violation = np.maximum(pos - upper, lower - pos)
    worst = float(np.nanmax(violation)) if len(t) else 0.0
    end = float(t[-1]) if len(t) else 0.0
    window = t >= (end - STEADY_WINDOW_S)
    outside = np.nonzero(norm >= SETTLING_THRESHOLD_M)[0]
    if len(t) == 0:
        settling = None
    elif outside.size == 0:
        settling = float(t[0])
    elif outside[-1] == len(t) - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1])
    late = t >= RMS_FROM_S
    out = {
        # a diverged run ended at or beyond a bound (or non-finite): reaching it counts
        "bound_violation": bool(worst >= 0.0) if diverged else bool(worst > 0.0),
        "bound_violation_m": max(0.0, worst),
        "max_abs_position_m": [float(v) for v in np.nanmax(np.abs(pos), axis=0)] if len(t) else [None] * 3,
        "steady_state_error_m": [_signed_max(e[window, i]) for i in range(3)],
        "steady_state_yaw_error_rad": _signed_max(e_yaw[window]),
        "settling_time_s": settling,
        "rms_position_error_m": float(np.sqrt(np.mean(norm[late] ** 2))) if late.any() else None,
    }
    if diverged:  # no steady state exists
        out.update(
            steady_state_error_m=[None, None, None],
            steady_state_yaw_error_rad=None,
            settling_time_s=None,
            rms_position_error_m=None,
        )
    return out


def truth_metrics(record) -> dict | None:
    """RMS over t >= 10 s against the estimate, against the simulator's ground truth (columns
    x_true, y_true, z_true) and the estimate's own error, total and per axis (m); None when the
    record has no truth on those rows. The true tracking error is (p_est - p_ref) - (p_est - p_true)
    on the rows that have a truth sample (`truth_rows` of `rows`)."""
    if "x_true" not in record.columns or len(record) == 0:
        return None
    late = record.column("t") >= RMS_FROM_S
    pos = np.stack([record.column(c) for c in ("x", "y", "z")], axis=1)[late]
    ref = np.stack([record.column(c) for c in ("x_d", "y_d", "z_d")], axis=1)[late]
    truth = np.stack([record.column(c) for c in ("x_true", "y_true", "z_true")], axis=1)[late]
    valid = np.all(np.isfinite(truth), axis=1)
    if not valid.any():
        return None
    e_est = pos - ref
    est_err = pos[valid] - truth[valid]
    true_err = e_est[valid] - est_err

    def rms(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))

    def axes(e: np.ndarray) -> list[float]:
        return [float(np.sqrt(np.mean(e[:, i] ** 2))) for i in range(3)]

    return {
        "rows": int(late.sum()),
        "truth_rows": int(valid.sum()),
        "rms_vs_estimate_m": rms(e_est),
        "rms_vs_truth_m": rms(true_err),
        "rms_vs_truth_axes_m": axes(true_err),
        "estimate_error_rms_m": rms(est_err),
        "estimate_error_rms_axes_m": axes(est_err),
    }
