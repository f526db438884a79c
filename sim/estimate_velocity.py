"""The velocity estimate's error in a recorded flight, and the fit of its coupling to the position's.

PX4 SIH's EKF reports a velocity that is off from the truth by 0.1 to 0.3 m/s RMS per axis over the
recorded figure-eights, and that error is mostly not noise of its own: it follows the position's
error, e_v = e_p' + k e_p (79 to 95 % of its mean square per axis), as in an EKF whose position
integrates its velocity and is pulled towards GNSS at the rate k (e_p' = e_v - k e_p).
sim/estimate_error.py's "coupled" velocity error is this relation, and its velocity noise the
rest; this module measures both from a recording (`python benchmarks/fit_estimate_error.py`
prints them, tests/test_estimate_velocity.py recomputes them) and replays a recorded error into
the in-process loop (sim.closed_loop.run's `estimate`).

The method, on the second link alone (LOCAL_POSITION_NED's position and velocity, the truth's
position through HOME_POSITION and its velocity, HIL_STATE_QUATERNION's vx, vy, vz):

- every series on LOCAL_POSITION_NED's vehicle clock (time_boot_ms); the truth by arrival time,
  through offboard.records.analysis's clock (the two links' alignment: the truth's own velocity agrees
  with its position's derivative, and shifting it by -0.3 to +0.3 s only raises the velocity
  error's RMS);
- over the metrics' window (t >= 10 s of the record's scenario): e_p = p_est - p_true, e_v =
  v_est - v_true (NED, turned to ENU), e_p' by a central difference over +-DERIVATIVE_HALF_S (the
  truth's latitude is quantized to 11 mm, so a 20 ms difference would be mostly quantization);
- k per axis by least squares of e_v - e_p' on e_p, through the origin (the coefficient of e_p'
  is 1 by the kinematics, not fitted); pooled over recordings by the sums of products.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from offboard.config.types import Config
from offboard.control.outer_loop import Method
from offboard.control.types import TranslationalState
from offboard.records.analysis import read_flight_csv, read_tlog
from offboard.records.metrics import RMS_FROM_S
from sim import closed_loop
from sim.dynamics import PlantState
from sim.estimate_spectrum import pooled_autocorrelation

DERIVATIVE_HALF_S = 0.25
TRUTH_VELOCITY_TYPE = "HIL_STATE_QUATERNION"  # PX4 SITL's truth with a velocity, cm/s NED


@dataclass
class VelocityErrors:
    """The estimate's errors over the window, ENU, on LOCAL_POSITION_NED's rows (m, m/s)."""

    t_s: np.ndarray
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    pos_rate_m_s: np.ndarray  # e_p', NaN where the difference's span leaves the window


def _ned_to_enu(a: np.ndarray) -> np.ndarray:
    return a[:, [1, 0, 2]] * np.array([1.0, 1.0, -1.0])


def _read_velocities(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """LOCAL_POSITION_NED as rows (time_boot s, vx, vy, vz) and the truth's (arrival s, vx, vy, vz), NED m/s."""
    log = mavutil.mavlink_connection(str(path))
    lpn, truth = [], []
    while (m := log.recv_match(type=["LOCAL_POSITION_NED", TRUTH_VELOCITY_TYPE])) is not None:
        if m.get_type() == "LOCAL_POSITION_NED":
            lpn.append((m.time_boot_ms * 1e-3, m.vx, m.vy, m.vz))
        else:
            truth.append((m._timestamp, m.vx * 0.01, m.vy * 0.01, m.vz * 0.01))
    return np.array(lpn, dtype=float).reshape(-1, 4), np.array(truth, dtype=float).reshape(-1, 4)


def recorded_velocity_errors(run_dir: str | Path, truth_shift_s: float = 0.0) -> VelocityErrors:
    """e_p, e_v and e_p' over the metrics' window (t >= 10 s of the record) of a recorded PX4 SITL
    run directory (flight.csv for the window, second-link.tlog for the rest; see the module
    docstring); truth_shift_s compares the estimate at t with the truth's velocity at t + shift
    (the alignment check)."""
    run_dir = Path(run_dir)
    table = read_flight_csv(run_dir / "flight.csv")
    late = table.t_vehicle_s[table.t_s >= RMS_FROM_S]
    e = recorded_estimate_errors(run_dir / "second-link.tlog", float(late.min()), truth_shift_s)
    w = (e.t_s >= float(late.min())) & (e.t_s <= float(late.max())) & np.all(np.isfinite(e.pos_rate_m_s), axis=1)
    return VelocityErrors(e.t_s[w], e.pos_m[w], e.vel_m_s[w], e.pos_rate_m_s[w])


def recorded_estimate_errors(tlog: str | Path, t_home_s: float, truth_shift_s: float = 0.0) -> VelocityErrors:
    """e_p, e_v and e_p' on every LOCAL_POSITION_NED instant of a PX4 SITL second link (vehicle
    clock; e_p' NaN within DERIVATIVE_HALF_S of the ends), the truth through the HOME_POSITION in
    effect at vehicle time t_home_s."""
    link = read_tlog(tlog)
    lpn_v, truth_v = _read_velocities(Path(tlog))
    if link.truth_type != TRUTH_VELOCITY_TYPE or truth_v.shape[0] == 0:
        raise ValueError(f"{tlog}: no {TRUTH_VELOCITY_TYPE} (the truth's velocity) in it")
    _, first = np.unique(link.lpn_time_boot_s, return_index=True)  # one row per vehicle instant
    t = link.lpn_time_boot_s[first]
    p_est, v_est = link.lpn_ned_m[first], lpn_v[np.argsort(lpn_v[:, 0], kind="stable")][:, 1:][first]
    t_truth = link.vehicle_time_of(link.truth_arrival_s)
    order = np.argsort(t_truth, kind="stable")
    home_arrival_s = float(np.interp(t_home_s, t_truth[order], link.truth_arrival_s[order]))
    p_true = link.truth_ned_m(link.home_at(home_arrival_s))
    e_p = p_est - np.stack([np.interp(t, t_truth[order], p_true[order, i]) for i in range(3)], axis=1)
    tv = link.vehicle_time_of(truth_v[:, 0])
    ov = np.argsort(tv, kind="stable")
    e_v = v_est - np.stack([np.interp(t + truth_shift_s, tv[ov], truth_v[ov, 1 + i]) for i in range(3)], axis=1)
    rate = np.full_like(e_p, np.nan)
    for i in range(3):
        ahead = np.interp(t + DERIVATIVE_HALF_S, t, e_p[:, i], right=np.nan)
        behind = np.interp(t - DERIVATIVE_HALF_S, t, e_p[:, i], left=np.nan)
        rate[:, i] = (ahead - behind) / (2.0 * DERIVATIVE_HALF_S)
    inside = (t >= t_truth.min()) & (t <= t_truth.max())
    return VelocityErrors(t[inside], _ned_to_enu(e_p[inside]), _ned_to_enu(e_v[inside]), _ned_to_enu(rate[inside]))


@dataclass
class CouplingFit:
    """k per ENU axis (1/s), the velocity error's RMS and what is left of it after e_p' + k e_p (m/s)."""

    k_per_s: list[float]
    rms_m_s: list[float]
    residual_rms_m_s: list[float]

    @property
    def explained(self) -> list[float]:
        """The fraction of the velocity error's mean square that e_p' + k e_p explains, per axis."""
        return [1.0 - (r / s) ** 2 for r, s in zip(self.residual_rms_m_s, self.rms_m_s)]


def fit_coupling(
    errors: list[VelocityErrors], axes_pooled: tuple[tuple[int, ...], ...] = ((0,), (1,), (2,))
) -> CouplingFit:
    """k by least squares of e_v - e_p' on e_p over all the recordings, one k per group of axes
    (((0, 1), (2,)): one horizontal and one vertical, as the preset carries it)."""
    k = [0.0, 0.0, 0.0]
    for group in axes_pooled:
        x = np.concatenate([e.pos_m[:, i] for e in errors for i in group])
        y = np.concatenate([e.vel_m_s[:, i] - e.pos_rate_m_s[:, i] for e in errors for i in group])
        for i in group:
            k[i] = float(x @ y / (x @ x))
    ev = np.concatenate([e.vel_m_s for e in errors])
    res = ev - np.concatenate([e.pos_rate_m_s + e.pos_m * np.array(k) for e in errors])
    return CouplingFit(
        k, [float(v) for v in np.sqrt(np.mean(ev**2, axis=0))], [float(v) for v in np.sqrt(np.mean(res**2, axis=0))]
    )


NOISE_FIT_LAGS_S = 2.0  # the residual is not a clean first order: fitted over 0-1 s, 0.94 s; over 0-3 s, 1.38 s


@dataclass
class NoiseFit:
    """The velocity error's rest after e_p' + k e_p: its RMS over all axes (m/s) and the time
    constant of the first order fitted to its pooled autocorrelation (s)."""

    rms_m_s: float
    time_constant_s: float


def fit_velocity_noise(errors: list[VelocityErrors], k_per_s: list[float], dt_s: float = 0.02) -> NoiseFit:
    """The rest r = e_v - e_p' - k e_p of every axis and recording: its RMS, and the time constant
    whose exp(-lag / tau) fits its pooled autocorrelation (sim.estimate_spectrum's method: mean
    kept, unbiased) over lags 0 to NOISE_FIT_LAGS_S by least squares (on a 10 ms grid of tau)."""
    k = np.asarray(k_per_s, dtype=float)
    series = [(e.vel_m_s - e.pos_rate_m_s - k * e.pos_m)[:, i] for e in errors for i in range(3)]
    n = int(round(NOISE_FIT_LAGS_S / dt_s))
    acf = pooled_autocorrelation(series, n)
    lags = np.arange(n + 1) * dt_s
    taus = np.arange(0.05, 10.0, 0.01)
    residual = [float(np.sum((acf - np.exp(-lags / tau)) ** 2)) for tau in taus]
    rms = float(np.sqrt(np.mean(np.concatenate(series) ** 2)))
    return NoiseFit(rms, float(taus[int(np.argmin(residual))]))


class RecordedEstimateError:
    """A recorded estimate's error replayed into the in-process loop (sim.closed_loop.run's
    `estimate`): at scenario time t the law sees truth + e_p and truth's velocity + e_v, the errors
    of vehicle time t + offset_s (the record's t_vehicle - t). Before the recording's first instant
    and after its last, its first and last values are held. velocity "recorded" (the default),
    "true" (e_v = 0), or "coupled" (e_v = e_p' + k e_p from the recorded e_p, the model's relation).
    e_p is replayed as recorded; a constant part of it only moves the truth, since the law tracks
    the estimate."""

    def __init__(self, errors: VelocityErrors, offset_s: float, velocity: str = "recorded", k_per_s=(0.0,) * 3):
        self.t_s = errors.t_s - offset_s
        self.pos_m = errors.pos_m
        if velocity == "recorded":
            self.vel_m_s = errors.vel_m_s
        elif velocity == "true":
            self.vel_m_s = np.zeros_like(errors.vel_m_s)
        elif velocity == "coupled":
            self.vel_m_s = np.nan_to_num(errors.pos_rate_m_s) + errors.pos_m * np.asarray(k_per_s, dtype=float)
        else:
            raise ValueError(f"velocity {velocity!r}: expected recorded, true or coupled")

    def __call__(self, t_s: float, truth: PlantState) -> TranslationalState:
        e_p = [float(np.interp(t_s, self.t_s, self.pos_m[:, i])) for i in range(3)]
        e_v = [float(np.interp(t_s, self.t_s, self.vel_m_s[:, i])) for i in range(3)]
        p, v = truth.pos_enu_m, truth.vel_enu_m_s
        return TranslationalState(
            (p[0] + e_p[0], p[1] + e_p[1], p[2] + e_p[2]), (v[0] + e_v[0], v[1] + e_v[1], v[2] + e_v[2])
        )

    def position_error_at(self, t_s: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(t_s, self.t_s, self.pos_m[:, i]) for i in range(3)], axis=1)


def replay_recorded_estimate(cfg: Config, run_dir: str | Path, velocity: str = "recorded") -> tuple[float, list[float]]:
    """Fly cfg (in process, the adaptive law) with the estimate error recorded in run_dir
    (sim/estimate_velocity.py's method; the whole second link) and return the RMS of estimate
    minus reference over t >= 10 s, total and per ENU axis (m): what the recorded flight's figure
    would be if the simulated vehicle, the controller and the inner loop were all right, and the
    estimate's error the only thing the vehicle lacked."""
    t, e = replay_tracking_error(cfg, run_dir, velocity)
    e = e[t >= RMS_FROM_S]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), [float(v) for v in np.sqrt(np.mean(e * e, axis=0))]


def replay_tracking_error(
    cfg: Config, run_dir: str | Path, velocity: str = "recorded"
) -> tuple[np.ndarray, np.ndarray]:
    """The replay's (see replay_recorded_estimate) scenario time (s) and estimate minus reference
    (ENU m), one row per outer period."""
    run_dir = Path(run_dir)
    table = read_flight_csv(run_dir / "flight.csv")
    offset_s = float(np.median(table.t_vehicle_s - table.t_s))
    errors = recorded_estimate_errors(run_dir / "second-link.tlog", float(table.t_vehicle_s[0]))
    k = cfg.tables["vehicle"]["estimate_position_correction_per_s"]
    replay = RecordedEstimateError(errors, offset_s, velocity, k)
    result = closed_loop.run(cfg, Method.ADAPTIVE, estimate=replay)
    if result.diverged:
        raise ValueError(f"the replay diverged at {result.diverged_at_s} s: {result.divergence_reason}")
    rec = result.record
    t = np.asarray(rec.column("t"))
    est = np.stack([rec.column(c) for c in "xyz"], axis=1) + replay.position_error_at(t)
    return t, est - np.stack([rec.column(c + "_d") for c in "xyz"], axis=1)
