"""The estimate error's spectrum: the second-order model (sim/estimate_error.py) against its theory
in long seeded runs, the first order unchanged bit for bit, the fit (sim/estimate_spectrum.py) on
synthetic data and on the recorded PX4 SIH figure-eights, and the preset that carries the fit."""

from __future__ import annotations

import math
import random
import tomllib
from pathlib import Path

import numpy as np
import pytest

from offboard.command.errors import ConfigError
from offboard.config import loading as config_mod
from sim.estimate_error import (
    EstimateError,
    EstimateErrorParams,
    second_order_noise_gain,
    second_order_transition,
)
from sim.estimate_spectrum import (
    ErrorShape,
    fit_first_order,
    fit_recordings,
    fit_second_order,
    low_frequency_fraction,
    model_autocorrelation,
    model_low_frequency_fraction,
    pooled_autocorrelation,
    recorded_error_enu_m,
    simulate_error_enu_m,
)

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parent.parent
PX4 = ROOT / "configs" / "px4-sih.toml"
PX4_DATA = ROOT / "tests" / "data" / "px4-sih"
DT = 0.02


def _second(corner_hz: float, damping: float, seed: int = 5) -> EstimateErrorParams:
    return EstimateErrorParams(0.188, 0.355, 1.0, 0.0, seed, "second-order", corner_hz, damping)


@pytest.fixture(scope="module")
def fitted_run() -> np.ndarray:
    """200 000 steps (4000 s) of the preset's fitted second order."""
    return simulate_error_enu_m(_second(0.047, 0.57), DT, 200_000)


def test_second_order_has_the_configured_rms(fitted_run):
    rms = np.sqrt(np.mean(fitted_run**2, axis=0))
    assert rms[0] == pytest.approx(0.188, rel=0.1) and rms[1] == pytest.approx(0.188, rel=0.1)
    assert rms[2] == pytest.approx(0.355, rel=0.1)


@pytest.mark.parametrize("damping", [0.3, 0.57, 1.0, 1.6])  # under-, critically and over-damped branches
def test_second_order_autocorrelation_is_its_theory(damping):
    run = simulate_error_enu_m(_second(0.05, damping, seed=11), DT, 100_000)
    acf = pooled_autocorrelation([run[:, i] for i in range(3)], 500)
    lags_s = np.array([0.5, 1.0, 3.0, 5.0, 8.0])
    theory = model_autocorrelation(lags_s, ErrorShape("second-order", corner_hz=0.05, damping=damping))
    assert acf[np.round(lags_s / DT).astype(int)] == pytest.approx(theory, abs=0.06)


def test_second_order_is_flat_at_short_lags_where_the_first_order_is_not(fitted_run):
    """The recorded PX4 SIH error: ~0.95 at 1 s; a first order of 3.5 s gives exp(-1 / 3.5) = 0.75."""
    acf = pooled_autocorrelation([fitted_run[:, i] for i in range(3)], 50)
    assert acf[50] > 0.93
    old = simulate_error_enu_m(EstimateErrorParams(0.2, 0.45, 3.5, 0.0, seed=5), DT, 100_000)
    assert pooled_autocorrelation([old[:, i] for i in range(3)], 50)[50] == pytest.approx(math.exp(-1 / 3.5), abs=0.04)


def test_low_frequency_power_fraction_of_a_long_run_is_the_spectrum_integral(fitted_run):
    fitted = ErrorShape("second-order", corner_hz=0.047, damping=0.57)
    fraction = np.mean([low_frequency_fraction(fitted_run[:, i], DT) for i in range(3)])
    assert fraction == pytest.approx(model_low_frequency_fraction(fitted), abs=0.03)
    assert model_low_frequency_fraction(fitted) > 0.95
    old = ErrorShape("first-order", time_constant_s=3.5)
    assert model_low_frequency_fraction(old) == pytest.approx(0.728, abs=1e-3)


def test_low_frequency_integral_matches_the_closed_form_of_two_stages():
    """zeta = 1: 1 / (1 + (w T)^2)^2 integrates to (atan u + u / (1 + u^2)) / (pi / 2), u = 2 pi f T."""
    corner = 0.08
    u = 0.1 / corner
    closed = (math.atan(u) + u / (1 + u * u)) / (math.pi / 2)
    assert model_low_frequency_fraction(ErrorShape("second-order", corner_hz=corner, damping=1.0)) == pytest.approx(
        closed, abs=1e-4
    )


@pytest.mark.parametrize("damping", [0.2, 0.7071, 1.0, 2.5])
def test_transition_is_the_matrix_exponential_and_keeps_the_stationary_covariance(damping):
    w, dt = 2 * math.pi * 0.3, 0.05
    A = w * np.array([[0.0, 1.0], [-1.0, -2.0 * damping]])
    expm, term = np.eye(2), np.eye(2)
    for k in range(1, 40):  # ||A dt|| < 1: the series converges to machine precision
        term = term @ (A * dt) / k
        expm = expm + term
    phi = second_order_transition(0.3, damping, dt)
    assert np.array(phi).reshape(2, 2) == pytest.approx(expm, abs=1e-12)
    l11, l21, l22 = second_order_noise_gain(phi)
    L, P = np.array([[l11, 0.0], [l21, l22]]), np.array(phi).reshape(2, 2)
    covariance = P @ P.T + L @ L.T
    assert covariance == pytest.approx(np.eye(2), abs=1e-12)


def test_second_order_is_seeded():
    a, b, c = (simulate_error_enu_m(_second(0.047, 0.57, seed=s), 0.01, 500) for s in (3, 3, 4))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def _old_first_order(h: float, v: float, tau_s: float, seed: int, dt_s: float, steps: int) -> list[tuple]:
    """The first-order process as sim/estimate_error.py computed it before the second order."""
    rng, a = random.Random(seed), math.exp(-dt_s / tau_s)
    b = math.sqrt(1.0 - a * a)
    e = (rng.gauss(0.0, h), rng.gauss(0.0, h), rng.gauss(0.0, v))
    out = [e]
    for _ in range(steps):
        e = (a * e[0] + b * rng.gauss(0.0, h), a * e[1] + b * rng.gauss(0.0, h), a * e[2] + b * rng.gauss(0.0, v))
        out.append(e)
    return out


def test_a_config_without_the_new_keys_flies_the_first_order_bit_for_bit():
    """ArduPilot's preset names none of the new keys: its error is the first-order sequence of before."""
    cfg = config_mod.load(ROOT / "configs" / "ardupilot-sitl.toml", "figure-eight-predicted")
    p = EstimateErrorParams.from_vehicle_table(cfg.tables["vehicle"])
    assert p.filter_kind == "first-order"
    model = EstimateError(p, 0.01)
    got = [model.offset_enu_m]
    for _ in range(2000):
        model.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        got.append(model.offset_enu_m)
    assert got == _old_first_order(p.horizontal_m, p.vertical_m, p.time_constant_s, p.seed, 0.01, 2000)


def test_the_filter_keys_are_checked():
    for key, bad, why in (
        ("estimate_error_filter", "third-order", "expected one of"),
        ("estimate_error_corner_hz", 0.0, "must be > 0"),
        ("estimate_error_damping", -0.5, "must be > 0"),
    ):
        with pytest.raises(ConfigError, match=f"vehicle.{key}: {why}"):
            config_mod.load(PX4, overrides={"vehicle": {key: bad}})


def test_the_fit_recovers_a_known_process():
    run = simulate_error_enu_m(_second(0.06, 0.8, seed=2), DT, 100_000)
    acf = pooled_autocorrelation([run[:, i] for i in range(3)], 500)
    fit = fit_second_order(acf, DT)
    assert fit.shape.corner_hz == pytest.approx(0.06, rel=0.1)
    assert fit.shape.damping == pytest.approx(0.8, rel=0.15)
    tau = simulate_error_enu_m(EstimateErrorParams(0.2, 0.2, 2.0, 0.0, seed=2), DT, 100_000)
    first = fit_first_order(pooled_autocorrelation([tau[:, i] for i in range(3)], 500), DT)
    assert first.shape.time_constant_s == pytest.approx(2.0, rel=0.1)


@pytest.fixture(scope="module")
def recorded_fit():
    errors = [recorded_error_enu_m(PX4_DATA / f) for f in ("runner-figure-eight", "native-figure-eight")]
    return fit_recordings(errors)


def test_the_recorded_px4_error_is_second_order_not_first(recorded_fit):
    """The recorded error is flat at 1 s; the second order fits its autocorrelation over 0 to 10 s
    more than ten times better than the best first order."""
    assert recorded_fit.acf[50] > 0.93
    assert recorded_fit.second_order.rms_residual < recorded_fit.first_order.rms_residual / 10
    assert recorded_fit.second_order.rms_residual < 0.01


def test_the_px4_preset_carries_the_fit(recorded_fit):
    preset = tomllib.loads(PX4.read_text())["presets"]["figure-eight-predicted"]["vehicle"]
    shape = recorded_fit.second_order.shape
    assert preset["estimate_error_filter"] == "second-order"
    assert preset["estimate_error_corner_hz"] == pytest.approx(shape.corner_hz, abs=0.0005)
    assert preset["estimate_error_damping"] == pytest.approx(shape.damping, abs=0.005)
    assert preset["estimate_error_horizontal_m"] == pytest.approx(recorded_fit.horizontal_m, abs=0.0005)
    assert preset["estimate_error_vertical_m"] == pytest.approx(recorded_fit.vertical_m, abs=0.0005)
