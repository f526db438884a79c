"""The velocity estimate's error coupled to the position's (sim/estimate_error.py, velocity_error =
"coupled": e_v = e_p' + k e_p), its fit on the recorded PX4 SIH figure-eights (sim/estimate_velocity.py),
and the preset that carries it."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from offboard.command.errors import ConfigError
from offboard.config import loading as config_mod
from offboard.config.types import Config
from offboard.records.analysis import read_flight_csv
from sim.dynamics import PlantState
from sim.estimate_error import EstimateError, EstimateErrorParams
from sim.estimate_velocity import (
    RecordedEstimateError,
    VelocityErrors,
    fit_coupling,
    fit_velocity_noise,
    recorded_velocity_errors,
    replay_recorded_estimate,
)
from sim.vehicle import reported_state

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parent.parent
PX4 = ROOT / "configs" / "px4-sih.toml"
PX4_DATA = ROOT / "tests" / "data" / "px4-sih"
FLIGHTS = ("runner-figure-eight", "native-figure-eight")
K = (1.17, 1.17, 0.43)
DT = 0.02
ZERO = (0.0, 0.0, 0.0)
NO_ERROR = {"estimate_error_horizontal_m": 0.0, "estimate_error_vertical_m": 0.0}


def _coupled(seed: int = 3, k=K, filter_kind: str = "second-order") -> EstimateErrorParams:
    return EstimateErrorParams(0.188, 0.355, 1.0, 0.0, seed, filter_kind, 0.047, 0.57, "coupled", k)


def _run(p: EstimateErrorParams, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The position's and the velocity's error, one row per step."""
    e = EstimateError(p, DT)
    pos, vel = [], []
    for _ in range(steps):
        e.step(ZERO, ZERO)
        est = e.apply(PlantState(ZERO, ZERO))
        pos.append(est.pos_enu_m)
        vel.append(est.vel_enu_m_s)
    return np.array(pos), np.array(vel)


def test_coupled_velocity_error_is_the_positions_rate_plus_k_times_it():
    """e_v - k e_p is the position error's derivative: its central difference, to within a tenth of
    its RMS (the noise's share of one step, ~12 % of e_p' per step, averages out over the two), and
    without k the velocity's error is that derivative alone."""
    pos, vel = _run(_coupled(), 20_000)
    rate = (pos[2:] - pos[:-2]) / (2.0 * DT)
    residual = vel[1:-1] - np.array(K) * pos[1:-1] - rate
    rate_rms = np.sqrt(np.mean(rate**2, axis=0))
    assert np.all(np.sqrt(np.mean(residual**2, axis=0)) < 0.1 * rate_rms)
    pos0, vel0 = _run(_coupled(k=ZERO), 20_000)
    rate0 = (pos0[2:] - pos0[:-2]) / (2.0 * DT)
    residual0 = np.sqrt(np.mean((vel0[1:-1] - rate0) ** 2, axis=0))
    assert np.all(residual0 < 0.1 * np.sqrt(np.mean(rate0**2, axis=0)))


def test_coupled_velocity_errors_rms_is_sigma_times_the_root_of_k2_plus_wn2():
    """Stationary: e_p and e_p' are uncorrelated, so RMS(e_v) = sigma sqrt(k^2 + w_n^2) per axis
    (PX4 SIH's preset: 0.227 m/s horizontally, 0.185 m/s vertically)."""
    _, vel = _run(_coupled(seed=11), 200_000)
    wn = 2.0 * math.pi * 0.047
    for i, sigma in enumerate((0.188, 0.188, 0.355)):
        expected = sigma * math.sqrt(K[i] ** 2 + wn**2)
        assert float(np.sqrt(np.mean(vel[:, i] ** 2))) == pytest.approx(expected, rel=0.15)


def test_the_velocity_stays_true_by_default_and_the_position_error_is_unchanged():
    """velocity_error "true" (the default) reports the true velocity; "coupled" leaves the
    position's error bit for bit as it was (the same seed, the same draws)."""
    true_v = EstimateErrorParams(0.188, 0.355, 1.0, 0.0, 3, "second-order", 0.047, 0.57)
    pos_t, vel_t = _run(true_v, 500)
    pos_c, vel_c = _run(_coupled(), 500)
    assert np.all(vel_t == 0.0)
    assert np.array_equal(pos_t, pos_c)
    assert np.all(np.abs(vel_c).max(axis=0) > 0.01)


def test_reported_state_carries_the_velocity_error_and_the_truth_message_stays_true():
    e = EstimateError(_coupled(), DT)
    for _ in range(50):
        e.step((1.0, 2.0, 3.0), (0.5, -0.5, 0.1))
    truth = PlantState((1.0, 2.0, 3.0), (0.5, -0.5, 0.1))
    est = reported_state(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, truth, e, None, 1.0)
    ev = e.velocity_error_enu_m_s
    assert est.vel_enu_m_s == pytest.approx(tuple(truth.vel_enu_m_s[i] + ev[i] for i in range(3)))
    assert reported_state(mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, truth, e, None, 1.0) == truth


def test_coupled_needs_the_second_order_and_k_is_nonnegative():
    over = {"estimate_error_horizontal_m": 0.2, "estimate_velocity_error": "coupled"}
    with pytest.raises(ConfigError, match="vehicle.estimate_velocity_error: coupled needs"):
        config_mod.load(PX4, "figure-eight", overrides={"vehicle": over})
    bad = {"estimate_position_correction_per_s": [1.0, 1.0, -0.1]}
    with pytest.raises(ConfigError, match="vehicle.estimate_position_correction_per_s"):
        config_mod.load(PX4, "figure-eight", overrides={"vehicle": bad})
    assert config_mod.load(PX4, "figure-eight").tables["vehicle"]["estimate_velocity_error"] == "true"


@pytest.fixture(scope="module")
def recorded():
    return [recorded_velocity_errors(PX4_DATA / f) for f in FLIGHTS]


def test_recorded_velocity_error_is_large_and_follows_the_positions(recorded):
    """Both PX4 SIH figure-eights (t >= 10 s): the velocity estimate is off by 0.11 to 0.32 m/s RMS
    per axis, and e_p' + k e_p explains at least 78 % of its mean square on every axis of each."""
    for e in recorded:
        fit = fit_coupling([e])
        assert all(0.1 < r < 0.35 for r in fit.rms_m_s), fit.rms_m_s
        assert min(fit.explained) > 0.78, fit.explained
        assert fit.k_per_s[0] == pytest.approx(1.2, abs=0.05)  # east
        assert fit.k_per_s[1] == pytest.approx(1.05, abs=0.06)  # north
        assert fit.k_per_s[2] == pytest.approx(0.425, abs=0.01)


def test_the_velocity_error_is_not_a_misaligned_truth(recorded):
    """Shifting the truth's velocity by up to 0.3 s either way lowers the velocity error's RMS by
    under 5 % on any axis: the error is the estimate's, not the two links' misalignment (at 0.6 m/s
    and 1 m/s^2, a 0.3 s lag alone would make 0.3 m/s)."""
    for flight, e in zip(FLIGHTS, recorded):
        rms0 = np.sqrt(np.mean(e.vel_m_s**2, axis=0))
        for shift_s in (-0.3, -0.1, 0.1, 0.3):
            shifted = recorded_velocity_errors(PX4_DATA / flight, shift_s).vel_m_s
            assert np.all(np.sqrt(np.mean(shifted**2, axis=0)) > 0.95 * rms0), (flight, shift_s)


def test_the_preset_carries_the_pooled_fit(recorded):
    """k pooled over both flights, one horizontal and one vertical, rounded to 0.01 /s, as the
    figure-eight-predicted preset carries it (docs/howto/vehicle-prediction.md, "A simulated vehicle
    that predicts real flights")."""
    fit = fit_coupling(recorded, ((0, 1), (2,)))
    v = config_mod.load(PX4, preset="figure-eight-predicted").tables["vehicle"]
    assert v["estimate_velocity_error"] == "coupled"
    assert tuple(v["estimate_position_correction_per_s"]) == pytest.approx(tuple(fit.k_per_s), abs=0.005)


def _recorded_rms_vs_estimate(run_dir: Path) -> tuple[float, np.ndarray]:
    """The recorded flight's RMS of estimate minus reference over t >= 10 s, total and per axis (m)."""
    table = read_flight_csv(run_dir / "flight.csv")
    e = (table.pos_enu_m - table.ref_enu_m)[table.t_s >= 10.0]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), np.sqrt(np.mean(e * e, axis=0))


@pytest.fixture(scope="module")
def exact_estimate_cfg() -> Config:
    """The predicted preset with its own error model off: the replay brings the error."""
    return config_mod.load(PX4, "figure-eight-predicted", {"vehicle": NO_ERROR})


def test_replaying_the_recorded_estimate_error_reproduces_the_recorded_flight(exact_estimate_cfg):
    """Our controller on the simulated PX4 SIH (identified inner loop, in process) with the runner
    flight's recorded estimate error (trimmed second link) gives the recorded 347 mm within 5 %,
    and each axis within 20 mm, the x excursion included: the vehicle lacked the estimate's error
    and nothing else. With the velocity true it gives under a third of it; with the model's
    coupled velocity (e_p' + k e_p of the recorded e_p) within 15 %."""
    run_dir = PX4_DATA / "runner-figure-eight"
    recorded, recorded_axes = _recorded_rms_vs_estimate(run_dir)
    assert recorded == pytest.approx(0.347, abs=0.001)
    replayed, axes = replay_recorded_estimate(exact_estimate_cfg, run_dir)
    assert replayed == pytest.approx(recorded, rel=0.05)
    assert np.all(np.abs(np.array(axes) - recorded_axes) < 0.020), (axes, recorded_axes)
    true_velocity, _ = replay_recorded_estimate(exact_estimate_cfg, run_dir, "true")
    assert true_velocity < recorded / 3.0
    coupled, _ = replay_recorded_estimate(exact_estimate_cfg, run_dir, "coupled")
    assert coupled == pytest.approx(recorded, rel=0.15)


def test_recorded_estimate_error_is_held_outside_its_span_and_checks_its_velocity_choice():
    t = np.array([1.0, 2.0])
    errors = VelocityErrors(t, np.array([[0.1, 0.2, 0.3], [0.2, 0.4, 0.6]]), np.ones((2, 3)), np.zeros((2, 3)))
    replay = RecordedEstimateError(errors, offset_s=1.0)
    truth = PlantState((1.0, 1.0, 1.0), (0.5, 0.5, 0.5))
    assert replay(-5.0, truth).pos_enu_m == pytest.approx((1.1, 1.2, 1.3))  # scenario t = vehicle t - 1
    assert replay(0.5, truth).pos_enu_m == pytest.approx((1.15, 1.3, 1.45))
    assert replay(9.0, truth).vel_enu_m_s == pytest.approx((1.5, 1.5, 1.5))
    coupled = RecordedEstimateError(errors, 1.0, "coupled", (2.0, 0.0, 1.0))
    assert coupled(1.0, truth).vel_enu_m_s == pytest.approx((0.9, 0.5, 1.1))
    with pytest.raises(ValueError, match="expected recorded, true or coupled"):
        RecordedEstimateError(errors, 1.0, "noisy")


def test_velocity_noise_is_seeded_first_order_noise_on_its_own_generator():
    """velocity_noise_m_s: the velocity's error gains a first-order process of that RMS and time
    constant (autocorrelation 1/e at tau), reproducible by seed; the position's error is the same
    sequence as without it."""
    base = EstimateErrorParams(0.188, 0.355, 1.0, 0.0, 4, "second-order", 0.047, 0.57)
    noisy = replace(base, velocity_noise_m_s=0.063, velocity_noise_time_constant_s=1.15)
    pos_b, vel_b = _run(base, 100_000)
    pos_n, vel_n = _run(noisy, 100_000)
    assert np.array_equal(pos_b, pos_n) and np.all(vel_b == 0.0)
    assert np.array_equal(_run(noisy, 100)[1], vel_n[:100])
    for i in range(3):
        x = vel_n[:, i]
        assert float(np.sqrt(np.mean(x**2))) == pytest.approx(0.063, rel=0.15)
        lag = round(1.15 / DT)
        assert float(np.dot(x[:-lag], x[lag:]) / np.dot(x[:-lag], x[:-lag])) == pytest.approx(math.exp(-1.0), abs=0.1)


def test_the_preset_carries_the_fitted_velocity_noise(recorded):
    """The rest of the recorded velocity error after e_p' + k e_p: 63 mm/s RMS, a first order of
    about 1.15 s (lags 0 to 2 s), as the preset carries it."""
    k = fit_coupling(recorded, ((0, 1), (2,))).k_per_s
    fit = fit_velocity_noise(recorded, k)
    v = config_mod.load(PX4, preset="figure-eight-predicted").tables["vehicle"]
    assert v["estimate_velocity_noise_m_s"] == pytest.approx(fit.rms_m_s, abs=0.0005)
    assert v["estimate_velocity_noise_time_constant_s"] == pytest.approx(fit.time_constant_s, abs=0.005)
    assert 0.04 < fit.rms_m_s < 0.09
