"""The least margin between reference and bound (offboard/control/barrier_margin.py): the sampled
loop's spectral radius, the margin where it reaches 1, the config refusing a reference closer
than that (issue 9's case: z_d 51 mm below the bound), the flight at the margin holding with the
paper's disturbances tripled, and `--duration` checking the reference it extends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.config.feasibility import check_reference, inner_response, paper_inner_lag_s
from offboard.config.types import Config
from offboard.control.barrier_margin import (
    AxisLoop,
    least_margin_m,
    least_margin_with_disturbance_m,
    sampled_spectral_radius,
)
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
    with pytest.raises(ConfigError, match=r"z comes within 51 mm of its upper bound 2.2 m.*stable only from 85 mm"):
        config.load(PAPER, None, {"trajectory": {"amplitude_z_m": 1.565}})


@pytest.mark.parametrize("method", [Method.ADAPTIVE, Method.NON_ADAPTIVE])
def test_at_the_margin_the_bound_holds_with_the_disturbances_tripled(method):
    """z_d peaking at 1.05 times the margin from the bound, the paper's force and torque
    disturbances tripled and the disturbance bound covering them: Methods 1 and 2 keep z below
    the bound."""
    base = config.load(PAPER, None, {"plant": _tripled(config.load(PAPER))})
    over = {"plant": _tripled(config.load(PAPER)), "limits": {"disturbance_bound_m_s2": _bound_m_s2(base)}}
    d = 1.05 * _margin(config.load(PAPER, None, over), 2, True)
    assert 0.09 < d < 0.1
    cfg = config.load(PAPER, None, {**over, "trajectory": {"amplitude_z_m": (2.2 - d) / PEAK}})
    r = run(cfg, method)
    assert not r.diverged, r.divergence_reason
    z = r.record.column("z")
    assert z.max() < 2.2
    assert z.max() > 2.2 - d - 0.005  # it did go there


def test_the_disturbance_bound_widens_the_margin_and_the_message_says_so():
    """The margin under a disturbance bound: D - d_max g_e(D) >= D_s, larger than the stability
    margin D_s alone, growing with the bound; the refusal names both."""
    axis = config.load(PAPER).bounds.axes()[2]
    loop = AxisLoop(10.0, 15.0, 0.01)
    d_s = least_margin_m(axis, 10.0, 15.0, 0.01, True)
    margins = [least_margin_with_disturbance_m(axis, loop, True, d) for d in (0.0, 0.36, 3.0, 10.0)]
    assert margins[0] == d_s and margins == sorted(margins) and margins[3] > d_s + 0.01
    over = {"trajectory": {"amplitude_z_m": (2.2 - 0.089) / PEAK}, "limits": {"disturbance_bound_m_s2": [0, 0, 3]}}
    with pytest.raises(ConfigError, match=r"stable only from 85 mm, and keeps the bound .* = 3 m/s\^2 from 93 mm"):
        config.load(PAPER, None, over)


def test_the_papers_inner_law_is_in_the_margin():
    """Without an [inner_loop] table the margin holds the paper's attitude law as a lag of
    K4 / (c K3) (27 ms for `best`): horizontally 169 mm (0.36 m/s^2), not the 100 mm of an instant inner loop,
    so the hover 120 mm from the bound that came within 4 mm of it is refused; the printed gains'
    20 s attitude lag is stable nowhere, which `paper-1khz` reports rather than refuses."""
    best = config.load(PAPER)
    assert paper_inner_lag_s(best.tables["attitude"]) == pytest.approx(0.0267, abs=1e-4)
    c = [2.08, 0.0, 1.0]
    hover = {"scenario": {"trajectory": "hover", "initial_position_m": c}, "trajectory": {"center_m": c}}
    with pytest.raises(
        ConfigError, match=r"x comes within 120 mm .* lag 27 ms .* stable only from 159 mm.* from 169 mm"
    ):
        config.load(PAPER, None, hover)
    printed = config.load(PAPER, "paper-1khz")
    assert "stable nowhere between the bounds" in printed.margin_warning
    with pytest.raises(ConfigError, match="stable nowhere"):
        check_reference(printed, printed.duration_s, enforce=True)  # what `offboard fly` does


def test_a_reference_that_needs_more_than_the_limits_is_refused():
    """The loop's answer to the disturbance bound must fit in the tilt and thrust limits on top of
    the reference's own acceleration, or the command is limited and the margin does not hold."""
    with pytest.raises(ConfigError, match="of upward acceleration"):
        config.load(PAPER, None, {"limits": {"thrust_max_n": 21.0, "disturbance_bound_m_s2": [0.0, 0.0, 1.0]}})
    with pytest.raises(ConfigError, match="of horizontal acceleration"):
        config.load(PAPER, None, {"limits": {"max_tilt_deg": 3.0}})
    config.load(PAPER, None, {"limits": {"max_tilt_deg": 15.0}})  # 0.5 m/s^2 and the answer to 0.36 fit in 15 deg


def test_a_longer_duration_checks_the_reference_it_adds():
    """z_d = 1.45 atan(0.1 t) is 210 mm inside the bound at the config's 50 s, but comes within
    the margin by 120 s and leaves the bounds by 1000 s: a --duration that long is refused."""
    cfg = config.load(PAPER, None, {"trajectory": {"amplitude_z_m": 1.45}})
    assert RunnerSettings.from_config(cfg, duration_s=50.0).duration_s == 50.0
    with pytest.raises(ConfigError, match="stable only from"):
        RunnerSettings.from_config(cfg, duration_s=120.0)
    with pytest.raises(ConfigError, match="not inside"):
        RunnerSettings.from_config(cfg, duration_s=1000.0)
    with pytest.raises(ConfigError, match="not one flight"):
        RunnerSettings.from_config(cfg, duration_s=1e9)  # refused at once, not after sampling it


def test_a_weighted_cross_term_holds_the_bound_much_nearer():
    """position.barrier_cross_weight = 100: the issue's case (51 mm) is accepted (the stability
    margin is 27 mm), and 1.05 times the margin under the tripled disturbances' bound holds with
    them; far from the bounds the paper run tracks as before (0.0613 against 0.0619 mm RMS)."""
    heavy = {"position": {"barrier_cross_weight": 100.0}}
    d_s = least_margin_m(config.load(PAPER).bounds.axes()[2], 10.0, 15.0, 0.01, True, 100.0)
    assert 0.025 < d_s < 0.03
    config.load(PAPER, None, {**heavy, "trajectory": {"amplitude_z_m": 1.565}})
    tripled = _tripled(config.load(PAPER))
    over = {**heavy, "plant": tripled}
    over["limits"] = {"disturbance_bound_m_s2": _bound_m_s2(config.load(PAPER, None, over))}
    d = 1.05 * _margin(config.load(PAPER, None, over), 2, True)
    assert d < 0.06
    cfg = config.load(PAPER, None, {**over, "trajectory": {"amplitude_z_m": (2.2 - d) / PEAK}})
    for method in (Method.ADAPTIVE, Method.NON_ADAPTIVE):
        r = run(cfg, method)
        assert not r.diverged, r.divergence_reason
        assert 2.2 - d - 0.005 < r.record.column("z").max() < 2.2


def test_the_default_cross_weight_is_the_papers_law_bit_for_bit():
    a = run(config.load(PAPER), Method.ADAPTIVE).record.array()
    b = run(config.load(PAPER, None, {"position": {"barrier_cross_weight": 1.0}}), Method.ADAPTIVE).record.array()
    assert np.array_equal(a, b, equal_nan=True)


def _tripled(cfg: Config) -> dict:
    keys = ("force_disturbance_bias_n", "force_disturbance_amplitude_n", "torque_disturbance_bias_n_m")
    return {k: [3 * x for x in cfg.tables["plant"][k]] for k in (*keys, "torque_disturbance_amplitude_n_m")}


def _tripled_paper() -> dict:
    return _tripled(config.load(PAPER))


def _bound_m_s2(cfg: Config) -> list[float]:
    """The disturbance bound of cfg's plant disturbance: its force peak over the true mass, per
    axis. (The model's mass error is not in it: Method 1 estimates it; Method 2 does not, and the
    barrier's stiffness near the bound absorbs it, as measured below.)"""
    pl, m_true = cfg.tables["plant"], cfg.plant.mass_kg
    return [
        (abs(b) + abs(a)) / m_true for b, a in zip(pl["force_disturbance_bias_n"], pl["force_disturbance_amplitude_n"])
    ]


def _margin(cfg: Config, axis: int, upper: bool) -> float:
    """The margin the config's check uses (with the identified inner loop's lag and delay when
    the config has an [inner_loop] table, and its disturbance bound)."""
    bs = cfg.backstepping
    lag, delay = inner_response(cfg.tables, cfg.given_sections)[1 if axis == 2 else 0]
    loop = AxisLoop(bs.k1[axis], bs.k2[axis], 1.0 / cfg.rates.outer_hz, bs.cross_weight, lag, delay)
    d_bar = cfg.tables["limits"]["disturbance_bound_m_s2"][axis]
    return least_margin_with_disturbance_m(cfg.bounds.axes()[axis], loop, upper, d_bar)


def _pushed_paper(axis: int, bounds: dict | None = None) -> Config:
    """The paper's trajectory with axis x or y's amplitude taken to 1.05 margins of its upper bound."""
    over: dict = {"bounds": bounds} if bounds else {}
    over["limits"] = {"disturbance_bound_m_s2": _bound_m_s2(config.load(PAPER, None, {"plant": _tripled_paper()}))}
    cfg = config.load(PAPER, None, over)
    d = 1.05 * _margin(cfg, axis, True)
    name = "amplitude_x_m" if axis == 0 else "amplitude_y_m"
    a = cfg.bounds.upper_m[axis] - d
    p0 = [0.0, a, 0.0] if axis == 1 else [0.0, cfg.tables["trajectory"]["amplitude_y_m"], 0.0]
    # start on the reference (the paper starts 1.5 m off it in y: a transient, not the margin's case)
    over = {**over, "trajectory": {name: a}, "plant": _tripled(cfg), "scenario": {"initial_position_m": p0}}
    return config.load(PAPER, None, over)


def _pushed_hover(axis: int, upper: bool) -> Config:
    """The PX4 SIH vehicle as predicted (its identified inner loop in-process, which the margin
    models: 100 ms + 150 ms) holding a hover 1.05 margins from a bound, no estimate error."""
    calm = {"estimate_error_horizontal_m": 0.0, "estimate_error_vertical_m": 0.0, "estimate_velocity_error": "true"}
    hover: dict = {"scenario": {"trajectory": "hover", "duration_s": 20.0}, "vehicle": calm}
    sih = config.load(PX4_SIH, "figure-eight-predicted", hover)
    tripled = config.load(PX4_SIH, "figure-eight-predicted", {**hover, "plant": _tripled(sih)})
    hover["limits"] = {"disturbance_bound_m_s2": _bound_m_s2(tripled)}
    cfg = config.load(PX4_SIH, "figure-eight-predicted", hover)
    d = 1.05 * _margin(cfg, axis, upper)
    c = list(cfg.tables["trajectory"]["center_m"])
    c[axis] = cfg.bounds.upper_m[axis] - d if upper else cfg.bounds.lower_m[axis] + d
    p0 = list(cfg.tables["scenario"]["initial_position_m"])
    p0[axis] = c[axis]
    over = {**hover, "trajectory": {"center_m": c}, "scenario": {**hover["scenario"], "initial_position_m": p0}}
    return config.load(PX4_SIH, "figure-eight-predicted", {**over, "plant": _tripled(cfg)})


def _pushed_eight(axis: int, lower: bool) -> Config:
    """The `best` preset flying a figure-eight (x = a sin wt, y = b sin 2wt / 2 about the origin
    at z = 1 m) with axis x's (a) or y's (b / 2) reach taken to 1.05 margins of a bound."""
    plant = _tripled_paper()
    base = {"scenario": {"trajectory": "figure_eight", "duration_s": 25.0, "initial_position_m": [0.0, 0.0, 1.0]}}
    base["plant"] = plant
    base["limits"] = {"disturbance_bound_m_s2": _bound_m_s2(config.load(PAPER, None, {"plant": plant}))}
    cfg = config.load(PAPER, None, {**base, "trajectory": {"center_m": [0.0, 0.0, 1.0], "omega_rad_s": 0.5}})
    reach = 2.2 - 1.05 * _margin(cfg, axis, not lower)
    shape = {"half_length_m": reach} if axis == 0 else {"half_width_m": 2.0 * reach}
    return config.load(PAPER, None, {**base, "trajectory": {"center_m": [0.0, 0.0, 1.0], "omega_rad_s": 0.5, **shape}})


def _pushed_paper_hover(axis: int) -> Config:
    """A hover of the `best` preset 1.05 margins from axis x's or y's upper bound, flown by the
    paper's inner law (its lag, 27 ms, is in the margin: without it a hover 120 mm from the bound
    passed the check and came within 4 mm of the bound with the disturbances tripled)."""
    plant = _tripled_paper()
    limits = {"disturbance_bound_m_s2": _bound_m_s2(config.load(PAPER, None, {"plant": plant}))}
    d = 1.05 * _margin(config.load(PAPER, None, {"plant": plant, "limits": limits}), axis, True)
    c = [0.0, 0.0, 1.0]
    c[axis] = 2.2 - d
    scenario = {"trajectory": "hover", "duration_s": 10.0, "initial_position_m": c}
    return config.load(
        PAPER, None, {"plant": plant, "limits": limits, "trajectory": {"center_m": c}, "scenario": scenario}
    )


PX4_SIH = "configs/px4-sih.toml"
PUSHED = {
    "hover, the paper's inner law, x upper bound": lambda: _pushed_paper_hover(0),
    "hover, the paper's inner law, y upper bound": lambda: _pushed_paper_hover(1),
    "figure-eight x, lower bound": lambda: _pushed_eight(0, True),
    "figure-eight y, upper bound": lambda: _pushed_eight(1, False),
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


# ---- over MAVLink: the runner against the simulated vehicle, lockstep ---------------------------


def _fly_over_mavlink(tmp_path, personality: str, sections: dict):
    from runner_support import write_config

    from offboard.link.endpoint import parse_endpoint
    from offboard.link.link import Link
    from offboard.records.flight_log import metrics_of
    from offboard.runner import Outcome, Pacing, Runner
    from sim.vehicle_process import SimVehicle

    path = write_config(tmp_path / "pushed.toml", **sections)
    cfg = config.load(path, "best")
    with SimVehicle(personality, path, "best", spawn="hover", lockstep=True) as v:
        link = Link(parse_endpoint(v.connect))
        try:
            result = Runner(cfg, RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP), link).run()
        finally:
            link.close()
    assert result.outcome is Outcome.COMPLETED, result.reason
    m, _, scn = metrics_of(result, cfg)
    return cfg, m, scn


@pytest.mark.timeout(120)
def test_over_mavlink_z_at_the_margin_of_its_upper_bound_holds(tmp_path):
    """The issue's case over MAVLink (PX4 personality): z_d peaking at 1.05 margins below the
    2.2 m bound (z_d = a atan(0.2 t) for 25 s), the paper's disturbances tripled in the vehicle's
    plant and the disturbance bound covering them: the runner flies it to the end, no bound
    crossed, and the vehicle did go there."""
    plant = _tripled_paper()
    limits = {"disturbance_bound_m_s2": _bound_m_s2(config.load(PAPER, None, {"plant": plant}))}
    d = 1.05 * _margin(config.load(PAPER, None, {"plant": plant, "limits": limits}), 2, True)
    trajectory = {"amplitude_z_m": (2.2 - d) / math.atan(0.2 * 25.0), "rate_z_1_s": 0.2}
    sections = {"plant": plant, "limits": limits, "trajectory": trajectory, "scenario": {"duration_s": 25.0}}
    cfg, m, scn = _fly_over_mavlink(tmp_path, "px4", sections)
    z = scn.column("z")
    assert not m["bound_violation"] and z.max() < 2.2
    assert z.max() > 2.2 - d - 0.005


@pytest.mark.timeout(120)
def test_over_mavlink_x_at_the_margin_of_offset_bounds_holds(tmp_path):
    """The paper's trajectory with x's amplitude at 1.05 margins of its upper bound, bounds offset
    to (-3.0, 2.2) on x, disturbances tripled, over MAVLink to the ArduPilot personality."""
    plant = _tripled_paper()
    bounds = {"lower_m": [-3.0, -2.2, -2.2]}
    limits = {"disturbance_bound_m_s2": _bound_m_s2(config.load(PAPER, None, {"plant": plant}))}
    d = 1.05 * _margin(config.load(PAPER, None, {"plant": plant, "limits": limits, "bounds": bounds}), 0, True)
    a = 2.2 - d
    y0 = config.load(PAPER).tables["trajectory"]["amplitude_y_m"]
    sections = {
        "plant": plant,
        "limits": limits,
        "bounds": bounds,
        "trajectory": {"amplitude_x_m": a},
        "scenario": {"duration_s": 15.0, "initial_position_m": [0.0, y0, 0.0]},
    }
    cfg, m, scn = _fly_over_mavlink(tmp_path, "ardupilot", sections)
    x = scn.column("x")
    assert not m["bound_violation"] and x.max() < 2.2
    assert x.max() > 2.2 - d - 0.005
