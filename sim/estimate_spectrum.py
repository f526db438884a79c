"""The estimate's error as a random process: its autocorrelation, its low-frequency power, and the
fit of sim/estimate_error.py's model to a recorded flight's estimate minus truth.

The method (run by `python benchmarks/fit_estimate_error.py`, checked by tests/test_estimate_spectrum.py):

- the error e = p_est - p_true over t >= 10 s of each recording, on the record's rows
  (offboard.records.analysis.align_truth), resampled to a uniform SAMPLE_S grid;
- the RMS per axis with the mean kept (the error of a stationary zero-mean process has the
  process's RMS as its expectation; the window's mean is part of the sample, not an offset);
- the autocorrelation with the mean kept, unbiased ((1 / (N - k)) sum e_i e_i+k over the lag-0
  value), pooled over the recordings and the axes (each normalized by its own lag 0, then
  averaged): its expectation is exactly the model's rho(k), so a least-squares fit of the model's
  rho over lags 0 to FIT_LAGS_S is unbiased, with no window correction;
- the low-frequency power fraction: the periodogram's power below LOW_HZ (the mean kept, so the
  DC bin counts) over its total, of the same window; a like-for-like figure only between windows
  of the same length (a 30 s window has three bins below 0.1 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from offboard.records.analysis import align_truth, read_flight_csv, read_tlog
from offboard.records.metrics import RMS_FROM_S
from sim.estimate_error import EstimateError, EstimateErrorParams

SAMPLE_S = 0.02  # the uniform grid the error is resampled to (recorded rows: 8 to 16 ms, jittered)
FIT_LAGS_S = 10.0
LOW_HZ = 0.1
FILTERS = ("first-order", "second-order")


def recorded_error_enu_m(run_dir: str | Path) -> np.ndarray:
    """The estimate minus the truth (ENU m, one row per SAMPLE_S) over t >= 10 s of a recorded run
    directory (flight.csv and second-link.tlog, as offboard analyze reads them)."""
    run_dir = Path(run_dir)
    table = read_flight_csv(run_dir / "flight.csv")
    aligned = align_truth(table, read_tlog(run_dir / "second-link.tlog"), RMS_FROM_S)
    late = table.t_s >= RMS_FROM_S
    t, e = table.t_vehicle_s[late], table.pos_enu_m[late] - aligned.truth_enu_m[late]
    ok = np.all(np.isfinite(e), axis=1)
    return resample(t[ok], e[ok])


def resample(t_s: np.ndarray, e: np.ndarray) -> np.ndarray:
    """e (N x 3) at times t_s, linearly interpolated onto a uniform SAMPLE_S grid from t_s[0]."""
    grid = np.arange(t_s[0], t_s[-1], SAMPLE_S)
    return np.stack([np.interp(grid, t_s, e[:, i]) for i in range(e.shape[1])], axis=1)


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Unbiased autocorrelation of one series with its mean kept, lags 0..max_lag, over lag 0."""
    n = x.size
    c = np.array([np.dot(x[: n - k], x[k:]) / (n - k) for k in range(max_lag + 1)])
    return c / c[0]


def pooled_autocorrelation(series: list[np.ndarray], max_lag: int) -> np.ndarray:
    """The mean of the series' autocorrelations (see the module docstring)."""
    return np.mean([autocorrelation(s, max_lag) for s in series], axis=0)


def low_frequency_fraction(x: np.ndarray, dt_s: float, below_hz: float = LOW_HZ) -> float:
    """Fraction of the periodogram's power (the mean kept) below `below_hz`."""
    p = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(x.size, dt_s)
    return float(p[f < below_hz].sum() / p.sum())


def lag_where_below(acf: np.ndarray, level: float, dt_s: float) -> float:
    """The first lag (s) at which the autocorrelation falls below `level` (nan if it never does)."""
    below = np.nonzero(acf < level)[0]
    return float(below[0] * dt_s) if below.size else math.nan


@dataclass(frozen=True)
class ErrorShape:
    """The filter of sim/estimate_error.py: first-order (time_constant_s) or second-order
    (corner_hz, damping); the RMS is a separate figure."""

    filter_kind: str
    time_constant_s: float = 1.0
    corner_hz: float = 0.05
    damping: float = math.sqrt(0.5)

    def describe(self) -> str:
        if self.filter_kind == "first-order":
            return f"first-order, time constant {self.time_constant_s:.2f} s"
        return f"second-order, corner {self.corner_hz:.4f} Hz, damping {self.damping:.2f}"


def model_autocorrelation(lags_s: np.ndarray, shape: ErrorShape) -> np.ndarray:
    """rho(tau) of the model: exp(-tau / T) for the first order; for the second order
    exp(-zeta w tau) (cos(nu tau) + zeta w / nu sin(nu tau)), nu = w sqrt(1 - zeta^2), w = 2 pi
    corner (cosh and sinh above zeta = 1, (1 + w tau) exp(-w tau) at zeta = 1)."""
    tau = np.abs(np.asarray(lags_s, dtype=float))
    if shape.filter_kind == "first-order":
        return np.exp(-tau / shape.time_constant_s)
    if shape.filter_kind != "second-order":
        raise ValueError(f"unknown filter {shape.filter_kind!r} (known: {', '.join(FILTERS)})")
    w, z = 2.0 * math.pi * shape.corner_hz, shape.damping
    nu = w * np.sqrt(complex(1.0 - z * z))
    if abs(nu) < 1e-9:
        return (1.0 + w * tau) * np.exp(-w * tau)
    return (np.exp(-z * w * tau) * (np.cos(nu * tau) + z * w / nu * np.sin(nu * tau))).real


def model_low_frequency_fraction(shape: ErrorShape, below_hz: float = LOW_HZ, points: int = 20001) -> float:
    """The process's (infinite-window) power fraction below `below_hz`: its spectrum
    1 / (1 + (w T)^2) or 1 / ((w_n^2 - w^2)^2 + (2 zeta w_n w)^2) integrated (trapezoid on atan-spaced
    frequencies for the tail)."""
    if shape.filter_kind == "first-order":
        return math.atan(2.0 * math.pi * below_hz * shape.time_constant_s) / (math.pi / 2.0)
    wn, z = 2.0 * math.pi * shape.corner_hz, shape.damping
    theta = np.linspace(0.0, math.pi / 2.0, points)[:-1]
    w = wn * np.tan(theta)  # w = wn tan(theta) covers 0..inf
    density = wn / np.cos(theta) ** 2 / ((wn**2 - w**2) ** 2 + (2.0 * z * wn * w) ** 2)
    cumulative = np.concatenate(([0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(theta))))
    return float(np.interp(2.0 * math.pi * below_hz, w, cumulative) / cumulative[-1])


@dataclass(frozen=True)
class Fit:
    """A least-squares fit of one model's rho to a pooled autocorrelation."""

    shape: ErrorShape
    rms_residual: float  # of rho over the fitted lags


def _lags(dt_s: float, max_lag_s: float) -> np.ndarray:
    return np.arange(int(round(max_lag_s / dt_s)) + 1) * dt_s


def _residual(acf: np.ndarray, lags: np.ndarray, shape: ErrorShape) -> float:
    return float(np.sqrt(np.mean((model_autocorrelation(lags, shape) - acf[: lags.size]) ** 2)))


def fit_first_order(acf: np.ndarray, dt_s: float, max_lag_s: float = FIT_LAGS_S) -> Fit:
    """The time constant minimizing the squared residual of rho over lags 0 to max_lag_s (a scan of
    log T over 0.05 to 100 s, refined around the best twice)."""
    lags = _lags(dt_s, max_lag_s)
    grid = np.geomspace(0.05, 100.0, 400)
    for _ in range(3):
        costs = [_residual(acf, lags, ErrorShape("first-order", time_constant_s=t)) for t in grid]
        i = int(np.argmin(costs))
        best = ErrorShape("first-order", time_constant_s=float(grid[i]))
        grid = np.geomspace(grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)], 41)
    return Fit(best, _residual(acf, lags, best))


def fit_second_order(acf: np.ndarray, dt_s: float, max_lag_s: float = FIT_LAGS_S) -> Fit:
    """(corner, damping) minimizing the squared residual of rho over lags 0 to max_lag_s: a grid
    over corner 0.005 to 1 Hz (log) and damping 0.05 to 3, refined around the best three times."""
    lags = _lags(dt_s, max_lag_s)
    corners, dampings = np.geomspace(0.005, 1.0, 120), np.linspace(0.05, 3.0, 119)
    for _ in range(4):
        costs = np.array(
            [
                [_residual(acf, lags, ErrorShape("second-order", corner_hz=c, damping=z)) for z in dampings]
                for c in corners
            ]
        )
        i, j = (int(k) for k in np.unravel_index(int(np.argmin(costs)), costs.shape))
        best = ErrorShape("second-order", corner_hz=float(corners[i]), damping=float(dampings[j]))
        corners = np.geomspace(corners[max(i - 1, 0)], corners[min(i + 1, corners.size - 1)], 21)
        dampings = np.linspace(dampings[max(j - 1, 0)], dampings[min(j + 1, dampings.size - 1)], 21)
    return Fit(best, _residual(acf, lags, best))


@dataclass(frozen=True)
class RecordedFit:
    """The model fitted to a set of recordings (see the module docstring)."""

    horizontal_m: float  # RMS per horizontal axis, the mean kept, pooled over x, y and the recordings
    vertical_m: float
    first_order: Fit
    second_order: Fit
    acf: np.ndarray  # pooled over every axis and recording, lags 0..FIT_LAGS_S by SAMPLE_S


def fit_recordings(errors_enu_m: list[np.ndarray], axes: tuple[int, ...] = (0, 1, 2)) -> RecordedFit:
    """Both models fitted to the pooled autocorrelation of `axes` of the recorded errors, and the
    RMS of each axis group (every recording weighted by its length)."""
    series = [e[:, i] for e in errors_enu_m for i in axes]
    acf = pooled_autocorrelation(series, int(round(FIT_LAGS_S / SAMPLE_S)))

    def rms(axes_of: tuple[int, ...]) -> float:
        return float(np.sqrt(np.mean(np.concatenate([e[:, i] ** 2 for e in errors_enu_m for i in axes_of]))))

    return RecordedFit(rms((0, 1)), rms((2,)), fit_first_order(acf, SAMPLE_S), fit_second_order(acf, SAMPLE_S), acf)


@dataclass(frozen=True)
class WindowStats:
    """What one window of an error series shows, per axis: RMS, mean, autocorrelation at 1 s,
    the lag where it falls below 1/e, and the power fraction below LOW_HZ."""

    rms_m: list[float]
    mean_m: list[float]
    acf_1s: list[float]
    lag_1_e_s: list[float]
    low_fraction: list[float]


def window_stats(e_enu_m: np.ndarray, dt_s: float = SAMPLE_S) -> WindowStats:
    """WindowStats of an N x 3 error series sampled every dt_s (the methods of the module docstring)."""
    max_lag = min(int(round(FIT_LAGS_S / dt_s)), e_enu_m.shape[0] - 1)
    acfs = [autocorrelation(e_enu_m[:, i], max_lag) for i in range(3)]
    k1 = int(round(1.0 / dt_s))
    return WindowStats(
        [float(np.sqrt(np.mean(e_enu_m[:, i] ** 2))) for i in range(3)],
        [float(np.mean(e_enu_m[:, i])) for i in range(3)],
        [float(a[k1]) for a in acfs],
        [lag_where_below(a, 1.0 / math.e, dt_s) for a in acfs],
        [low_frequency_fraction(e_enu_m[:, i], dt_s) for i in range(3)],
    )


def simulate_error_enu_m(params: EstimateErrorParams, dt_s: float, steps: int) -> np.ndarray:
    """The model's error (steps x 3, m) from its stationary start, one row per step of dt_s."""
    model = EstimateError(params, dt_s)
    out = np.empty((steps, 3))
    for k in range(steps):
        out[k] = model.offset_enu_m
        model.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    return out
