"""The least margin between reference and bound (offboard/control/barrier_margin.py): the sampled
loop's spectral radius, the margin where it reaches 1, the config refusing a reference closer
than that (issue 9's case: z_d 51 mm below the bound), the flight at the margin holding with the
paper's disturbances tripled, and `--duration` checking the reference it extends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard import config
from offboard.control.barrier_margin import least_margin_m, sampled_spectral_radius
from offboard.control.outer_loop import Method
from offboard.runner.settings import RunnerSettings
from sim.closed_loop import run

PAPER = "configs/paper.toml"
PEAK = math.atan(0.1 * 50.0)  # the paper's z_d = a_z atan(0.1 t) at the end of its 50 s


def test_the_spectral_radius_is_that_of_the_sampled_matrix():
    rng = np.random.default_rng(4)
    for _ in range(200):
        h, k1, k2, dt = rng.uniform(0, 300), rng.uniform(0.1, 20), rng.uniform(0.1, 20), rng.uniform(0.001, 0.05)
        kp, kd = k1 * k2 + h * h, k1 + k2
        A = np.array([[1 - kp * dt * dt / 2, dt - kd * dt * dt / 2], [-kp * dt, 1 - kd * dt]])
        assert sampled_spectral_radius(h, k1, k2, dt) == pytest.approx(max(abs(np.linalg.eigvals(A))), rel=1e-9)


def test_the_margin_is_where_the_radius_reaches_one():
    axis = config.load(PAPER).bounds.axes()[2]
    d = least_margin_m(axis, 10.0, 15.0, 0.01, upper=True)
    assert 0.08 < d < 0.09  # the best preset's z at 100 Hz: 85 mm
    assert sampled_spectral_radius(axis.h(axis.upper - 0.99 * d), 10.0, 15.0, 0.01) > 1.0
    assert sampled_spectral_radius(axis.h(axis.upper - 1.01 * d), 10.0, 15.0, 0.01) < 1.0
    # a faster outer loop holds a stiffer barrier: the margin shrinks
    assert least_margin_m(axis, 10.0, 15.0, 0.002, upper=True) < d / 1.5


def test_the_config_refuses_a_reference_closer_than_the_margin():
    """Issue 9's case: amplitude_z_m = 1.565 puts z_d 51 mm below the 2.2 m bound; the loop
    diverged there (48.5 s) and now the config says why, with the computed margin."""
    with pytest.raises(
        config.ConfigError, match=r"z comes within 51 mm of its upper bound 2.2 m.*stable only from 85 mm"
    ):
        config.load(PAPER, None, {"trajectory": {"amplitude_z_m": 1.565}})


@pytest.mark.parametrize("method", [Method.ADAPTIVE, Method.NON_ADAPTIVE])
def test_at_the_margin_the_bound_holds_with_the_disturbances_tripled(method):
    """z_d peaking at 1.05 times the margin from the bound (89 mm), the paper's force and torque
    disturbances tripled: Methods 1 and 2 keep z below the bound."""
    base = config.load(PAPER)
    d = 1.05 * least_margin_m(base.bounds.axes()[2], *base.backstepping.k1[2:], *base.backstepping.k2[2:], 0.01, True)
    keys = ("force_disturbance_bias_n", "force_disturbance_amplitude_n", "torque_disturbance_bias_n_m")
    tripled = {k: [3 * x for x in base.tables["plant"][k]] for k in (*keys, "torque_disturbance_amplitude_n_m")}
    cfg = config.load(PAPER, None, {"trajectory": {"amplitude_z_m": (2.2 - d) / PEAK}, "plant": tripled})
    r = run(cfg, method)
    assert not r.diverged, r.divergence_reason
    z = r.record.column("z")
    assert z.max() < 2.2
    assert z.max() > 2.2 - d - 0.005  # it did go there


def test_a_longer_duration_checks_the_reference_it_adds():
    """z_d = 1.45 atan(0.1 t) is 210 mm inside the bound at the config's 50 s, but comes within
    the margin by 120 s and leaves the bounds by 1000 s: a --duration that long is refused."""
    cfg = config.load(PAPER, None, {"trajectory": {"amplitude_z_m": 1.45}})
    assert RunnerSettings.from_config(cfg, duration_s=50.0).duration_s == 50.0
    with pytest.raises(config.ConfigError, match="stable only from"):
        RunnerSettings.from_config(cfg, duration_s=120.0)
    with pytest.raises(config.ConfigError, match="not inside"):
        RunnerSettings.from_config(cfg, duration_s=1000.0)
    with pytest.raises(config.ConfigError, match="not one flight"):
        RunnerSettings.from_config(cfg, duration_s=1e9)  # refused at once, not after sampling it


def test_a_weighted_cross_term_holds_the_bound_much_nearer():
    """position.barrier_cross_weight = 100: the issue's case (51 mm) is accepted (the margin is
    27 mm), and 1.05 times that margin (28 mm) holds with the disturbances tripled; far from the
    bounds the paper run tracks as before (0.0613 against 0.0619 mm RMS)."""
    base = config.load(PAPER, None, {"position": {"barrier_cross_weight": 100.0}})
    d = least_margin_m(base.bounds.axes()[2], 10.0, 15.0, 0.01, True, 100.0)
    assert 0.025 < d < 0.03
    config.load(PAPER, None, {"trajectory": {"amplitude_z_m": 1.565}, "position": {"barrier_cross_weight": 100.0}})
    keys = ("force_disturbance_bias_n", "force_disturbance_amplitude_n", "torque_disturbance_bias_n_m")
    tripled = {k: [3 * x for x in base.tables["plant"][k]] for k in (*keys, "torque_disturbance_amplitude_n_m")}
    over = {"trajectory": {"amplitude_z_m": (2.2 - 1.05 * d) / PEAK}, "plant": tripled}
    cfg = config.load(PAPER, None, {**over, "position": {"barrier_cross_weight": 100.0}})
    for method in (Method.ADAPTIVE, Method.NON_ADAPTIVE):
        r = run(cfg, method)
        assert not r.diverged, r.divergence_reason
        assert 2.2 - 1.05 * d - 0.005 < r.record.column("z").max() < 2.2


def test_the_default_cross_weight_is_the_papers_law_bit_for_bit():
    a = run(config.load(PAPER), Method.ADAPTIVE).record.array()
    b = run(config.load(PAPER, None, {"position": {"barrier_cross_weight": 1.0}}), Method.ADAPTIVE).record.array()
    assert np.array_equal(a, b, equal_nan=True)


def _tripled(cfg: config.Config) -> dict:
    keys = ("force_disturbance_bias_n", "force_disturbance_amplitude_n", "torque_disturbance_bias_n_m")
    return {k: [3 * x for x in cfg.tables["plant"][k]] for k in (*keys, "torque_disturbance_amplitude_n_m")}


def _margin(cfg: config.Config, axis: int, upper: bool) -> float:
    """The margin the config's check uses (with the identified inner loop's lag and delay when
    the config has an [inner_loop] table)."""
    bs = cfg.backstepping
    lag, delay = config._inner_response(cfg.tables, cfg.given_sections)[1 if axis == 2 else 0]
    dt = 1.0 / cfg.rates.outer_hz
    return least_margin_m(cfg.bounds.axes()[axis], bs.k1[axis], bs.k2[axis], dt, upper, 1.0, lag, delay)


def _pushed_paper(axis: int, bounds: dict | None = None) -> config.Config:
    """The paper's trajectory with axis x or y's amplitude taken to 1.05 margins of its upper bound."""
    over: dict = {"bounds": bounds} if bounds else {}
    cfg = config.load(PAPER, None, over)
    d = 1.05 * _margin(cfg, axis, True)
    name = "amplitude_x_m" if axis == 0 else "amplitude_y_m"
    a = cfg.bounds.upper_m[axis] - d
    p0 = [0.0, a, 0.0] if axis == 1 else [0.0, cfg.tables["trajectory"]["amplitude_y_m"], 0.0]
    # start on the reference (the paper starts 1.5 m off it in y: a transient, not the margin's case)
    over = {**over, "trajectory": {name: a}, "plant": _tripled(cfg), "scenario": {"initial_position_m": p0}}
    return config.load(PAPER, None, over)


def _pushed_hover(axis: int, upper: bool) -> config.Config:
    """The PX4 SIH vehicle as predicted (its identified inner loop in-process, which the margin
    models: 100 ms + 150 ms) holding a hover 1.05 margins from a bound, no estimate error."""
    calm = {"estimate_error_horizontal_m": 0.0, "estimate_error_vertical_m": 0.0, "estimate_velocity_error": "true"}
    hover = {"scenario": {"trajectory": "hover", "duration_s": 20.0}, "vehicle": calm}
    cfg = config.load(PX4_SIH, "figure-eight-predicted", hover)
    d = 1.05 * _margin(cfg, axis, upper)
    c = list(cfg.tables["trajectory"]["center_m"])
    c[axis] = cfg.bounds.upper_m[axis] - d if upper else cfg.bounds.lower_m[axis] + d
    p0 = list(cfg.tables["scenario"]["initial_position_m"])
    p0[axis] = c[axis]
    over = {**hover, "trajectory": {"center_m": c}, "scenario": {**hover["scenario"], "initial_position_m": p0}}
    return config.load(PX4_SIH, "figure-eight-predicted", {**over, "plant": _tripled(cfg)})


PX4_SIH = "configs/px4-sih.toml"
PUSHED = {
    "paper x, both bounds": lambda: _pushed_paper(0),
    "paper y, both bounds": lambda: _pushed_paper(1),
    "paper x, offset bounds (-3.0, 2.2)": lambda: _pushed_paper(0, {"lower_m": [-3.0, -2.2, -2.2]}),
    "hover at the z lower bound": lambda: _pushed_hover(2, False),
    "hover at the z upper bound": lambda: _pushed_hover(2, True),
    "hover at the y upper bound": lambda: _pushed_hover(1, True),
}


@pytest.mark.parametrize("case", list(PUSHED))
def test_references_at_the_margin_of_each_bound_hold_with_the_disturbances_tripled(case):
    """Within 5 % of the computed margin of a bound, on each axis, symmetric and offset bounds,
    the paper's trajectory (from on the reference) and a hover through PX4 SIH's identified loop,
    the disturbance tripled: Method 1 crosses no bound."""
    cfg = PUSHED[case]()
    r = run(cfg, Method.ADAPTIVE)
    assert not r.diverged, r.divergence_reason
    pos = np.stack([r.record.column(c) for c in "xyz"], 1)
    lo, hi = np.array(cfg.bounds.lower_m), np.array(cfg.bounds.upper_m)
    assert (pos > lo).all() and (pos < hi).all()
