"""Moving corridors (issue 11, item 2): the barrier with time-varying bounds, the law, the config,
the in-process closed loop and a loopback flight."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.control.barrier import AxisBarrier, BarrierForm, PositionBounds
from offboard.control.corridor import MovingBox, Tube, WidthSchedule, with_corridor
from offboard.control.position import (
    BacksteppingParams,
    NominalModel,
    PositionAdaptiveState,
    backstepping_law,
    moving_axis_terms,
)
from offboard.control.types import ReferenceSample, TranslationalState

rate = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
acc = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)


@st.composite
def moving_axis(draw):
    """An axis whose walls move (rates and accelerations), and a point inside it with a velocity."""
    lo = draw(st.floats(min_value=-20.0, max_value=20.0))
    width = draw(st.floats(min_value=0.1, max_value=10.0))
    u = draw(st.floats(min_value=0.05, max_value=0.95))
    b = AxisBarrier(lo, lo + width, BarrierForm.CENTERED, 0, draw(rate), draw(rate), draw(acc), draw(acc))
    return b, lo + u * width, draw(rate)


def walls_after(b: AxisBarrier, t: float) -> AxisBarrier:
    """The axis t seconds later, its walls moving with constant acceleration."""
    return AxisBarrier(
        b.lower + b.lower_rate * t + 0.5 * b.lower_acc * t * t,
        b.upper + b.upper_rate * t + 0.5 * b.upper_acc * t * t,
        b.form,
        b.axis,
        b.lower_rate + b.lower_acc * t,
        b.upper_rate + b.upper_acc * t,
        b.lower_acc,
        b.upper_acc,
    )


def d_dt(fn, h):
    """d fn/dt at 0: central differences at h and h/2, Richardson-extrapolated (error O(h^4))."""
    d1, d2 = (fn(h) - fn(-h)) / (2.0 * h), (fn(0.5 * h) - fn(-0.5 * h)) / h
    return (4.0 * d2 - d1) / 3.0


def step_of(b: AxisBarrier) -> float:
    """A finite-difference step small next to the distances to both walls."""
    return 1e-6 * (b.upper - b.lower)


# ---- the transform with moving bounds ---------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(moving_axis(), st.floats(min_value=-1e6, max_value=1e6))
def test_the_transform_is_a_bijection_of_the_moving_box_onto_r_with_h_positive(axis, xi):
    b, x, _ = axis
    assert b.h(x) > 0.0
    assert b.inverse(b.xi(x)) == pytest.approx(x, abs=1e-9 * max(1.0, abs(x)))
    y = b.inverse(xi)
    assert b.lower < y < b.upper


@settings(max_examples=300, deadline=None)
@given(moving_axis())
def test_partials_match_finite_differences_in_x_l_u_and_t(axis):
    b, x, v = axis
    h = step_of(b)
    # in x: H
    assert b.h(x) == pytest.approx((b.xi(x + h) - b.xi(x - h)) / (2 * h), rel=1e-5)
    # in l and u: P with a unit rate of one wall is d xi/dl (d xi/du)
    only_l = AxisBarrier(b.lower, b.upper, lower_rate=1.0)
    only_u = AxisBarrier(b.lower, b.upper, upper_rate=1.0)
    dxi_dl = (AxisBarrier(b.lower + h, b.upper).xi(x) - AxisBarrier(b.lower - h, b.upper).xi(x)) / (2 * h)
    dxi_du = (AxisBarrier(b.lower, b.upper + h).xi(x) - AxisBarrier(b.lower, b.upper - h).xi(x)) / (2 * h)
    assert only_l.partial_t(x) == pytest.approx(dxi_dl, rel=1e-5)
    assert only_u.partial_t(x) == pytest.approx(dxi_du, rel=1e-5)
    # in t: P at fixed x, dH/dt and dP/dt along x(t) = x + v t with the walls moving
    # the scale of each term (1/d^2, 1/d^3 at the nearer wall): the differences' rounding is relative to it
    near = min(x - b.lower, b.upper - x)
    # the step: 0.2 % of the time the nearer wall takes to move by the distance to it (the terms
    # change on that scale, so Richardson's O(dt^4) truncation is ~1e-11 relative); a step tied to
    # `h` instead was so short that rounding in P (~1e3 near a wall) swamped a rate of ~0.5
    # (a 0.1 m box closing at 1.8 m/s, found by hypothesis: 3e-4 off at dt = 2e-6, 8e-6 at 1e-4)
    dt = 0.002 * near / (1.0 + abs(b.lower_rate) + abs(b.upper_rate) + abs(v))
    p_fd = d_dt(lambda s: walls_after(b, s).xi(x), dt)
    assert b.partial_t(x) == pytest.approx(p_fd, rel=1e-5, abs=1e-9 / near**2)
    h_fd = d_dt(lambda s: walls_after(b, s).h(x + v * s), dt)
    assert b.h_rate(x, v) == pytest.approx(h_fd, rel=1e-5, abs=1e-9 / near**3)
    dp_fd = d_dt(lambda s: walls_after(b, s).partial_t(x + v * s), dt)
    assert b.partial_t_rate(x, v) == pytest.approx(dp_fd, rel=1e-5, abs=1e-9 / near**3)


@settings(max_examples=200, deadline=None)
@given(moving_axis(), st.floats(min_value=0.1, max_value=0.9), rate, acc, st.floats(min_value=0.5, max_value=10.0))
def test_the_laws_alpha_dot_is_the_derivative_of_alpha_along_the_motion(axis, ud, vd, ad, k1):
    """alpha depends on x, the reference and the walls (not on the vehicle's velocity), so its
    derivative along x + v t, x_d + v_d t + a_d t^2 / 2 and the moving walls is alpha-dot."""
    b, x, v = axis
    xd = b.lower + ud * (b.upper - b.lower)

    def alpha(s: float) -> float:
        xd_s, vd_s = xd + vd * s + 0.5 * ad * s * s, vd + ad * s
        _, e2, _, _ = moving_axis_terms(walls_after(b, s), x + v * s, v, xd_s, vd_s, ad, k1)
        return v - e2

    _, _, _, dalpha = moving_axis_terms(b, x, v, xd, vd, ad, k1)
    dt = step_of(b) / (1.0 + abs(b.lower_rate) + abs(b.upper_rate) + abs(v) + abs(vd))
    assert dalpha == pytest.approx(d_dt(alpha, dt), rel=1e-4, abs=1e-5 * (1.0 + abs(alpha(0.0))))


@settings(max_examples=200, deadline=None)
@given(moving_axis(), st.floats(min_value=0.1, max_value=0.9), rate, acc, st.floats(min_value=0.5, max_value=10.0))
def test_the_moving_law_with_the_walls_at_rest_is_the_fixed_law(axis, ud, vd, ad, k1):
    b, x, v = axis
    rest = AxisBarrier(b.lower, b.upper)
    xd = b.lower + ud * (b.upper - b.lower)
    h, hd = rest.h(x), rest.h(xd)
    e1 = rest.xi(x) - rest.xi(xd)
    num = hd * vd - k1 * e1
    fixed_dalpha = (rest.dh_dx(xd) * vd * vd + hd * ad - k1 * (h * v - hd * vd)) / h - rest.dh_dt(x, v) * num / (h * h)
    got = moving_axis_terms(rest, x, v, xd, vd, ad, k1)
    assert got[:3] == (e1, v - num / h, h)  # the same arithmetic, bit for bit
    assert got[3] == pytest.approx(fixed_dalpha, rel=1e-9, abs=1e-9 * (1.0 + abs(num / h)))


def test_a_corridor_at_rest_flies_the_fixed_law_bit_for_bit():
    """A box that neither moves nor narrows gives the same PositionBounds as [bounds]: the law's
    output is identical (==), not just close."""
    box = MovingBox((0.0, 0.0, 1.0), WidthSchedule((2.0, 2.0, 1.5)))
    fixed = PositionBounds((-2.0, -2.0, -0.5), (2.0, 2.0, 2.5))
    state = TranslationalState((0.3, -0.2, 1.1), (0.1, 0.4, -0.3))
    ref = ReferenceSample((0.5, 0.1, 1.3), (0.2, -0.1, 0.05), (0.01, 0.3, -0.2))
    m, p, a = NominalModel(), BacksteppingParams(), PositionAdaptiveState((0.1, 0.2, 0.3))
    assert box.bounds_at(7.0) == fixed
    assert backstepping_law(state, ref, box.bounds_at(7.0), m, p, a) == backstepping_law(state, ref, fixed, m, p, a)


def test_the_paper_form_is_refused_for_moving_bounds():
    with pytest.raises(ValueError, match="centered barrier form only"):
        AxisBarrier(-1.0, 1.0, BarrierForm.PAPER, 0, 0.5)


# ---- corridors ----------------------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(st.floats(min_value=0.0, max_value=30.0), st.floats(min_value=0.05, max_value=1.0))
def test_width_schedule_derivatives_match_finite_differences(t, factor):
    sched = WidthSchedule((1.0, 0.5, 2.0), factor, 5.0, 10.0)
    w, dw, ddw = sched.at(t)
    h = 1e-5
    for i in range(3):
        assert dw[i] == pytest.approx((sched.at(t + h)[0][i] - sched.at(t - h)[0][i]) / (2 * h), abs=1e-6)
        assert ddw[i] == pytest.approx((sched.at(t + h)[1][i] - sched.at(t - h)[1][i]) / (2 * h), abs=1e-5)
        assert sched.least_m[i] <= w[i] <= sched.initial_m[i] * (1.0 + 1e-15)  # to the rounding of w0
    assert sched.at(40.0)[0] == pytest.approx(sched.least_m)


@settings(max_examples=100, deadline=None)
@given(st.floats(min_value=0.0, max_value=60.0))
def test_moving_box_walls_have_the_derivatives_they_claim(t):
    width = WidthSchedule((2.0, 2.0, 1.0), 0.5, 2.0, 8.0)
    box = MovingBox((0.0, 0.0, 1.0), width, (0.1, -0.05, 0.0), (0.3, 0.0, 0.2), 0.4)
    h = 1e-5
    a, b, c = box.walls_at(t - h), box.walls_at(t), box.walls_at(t + h)
    for i in range(3):
        assert b.lower_rate_m_s[i] == pytest.approx((c.lower_m[i] - a.lower_m[i]) / (2 * h), abs=1e-6)
        assert b.upper_rate_m_s[i] == pytest.approx((c.upper_m[i] - a.upper_m[i]) / (2 * h), abs=1e-6)
        assert b.lower_acc_m_s2[i] == pytest.approx((c.lower_rate_m_s[i] - a.lower_rate_m_s[i]) / (2 * h), abs=1e-5)
        assert b.upper_acc_m_s2[i] == pytest.approx((c.upper_rate_m_s[i] - a.upper_rate_m_s[i]) / (2 * h), abs=1e-5)


def test_sampled_walls_are_the_walls_at_each_time():
    """walls_sampled (the config's checks, vectorized) agrees with walls_at (what the law flies)."""
    import numpy as np

    from offboard.reference.trajectory import PaperTrajectory

    width = WidthSchedule((2.0, 1.0, 0.5), 0.3, 2.0, 8.0)
    ts = np.arange(0, 1501) * 0.01
    for corridor in (
        MovingBox((0.0, 0.0, 1.0), width, (0.1, -0.05, 0.02), (0.3, 0.0, 0.2), 0.4),
        Tube(PaperTrajectory(2.0, 1.5, 0.5, 1.0, 0.1, 0.1, 0.1), width),
    ):
        lower, upper = corridor.walls_sampled(ts)
        for k in range(0, len(ts), 37):
            w = corridor.walls_at(float(ts[k]))
            assert lower[k] == pytest.approx(w.lower_m, abs=1e-12)
            assert upper[k] == pytest.approx(w.upper_m, abs=1e-12)


def test_the_tube_keeps_the_reference_centred():
    from offboard.reference.trajectory import PaperTrajectory

    ref = PaperTrajectory(2.0, 1.5, 0.5, 1.0, 0.1, 0.1, 0.1)
    tube = Tube(ref, WidthSchedule((1.0, 1.0, 0.5), 0.2, 1.0, 4.0))
    for t in (0.0, 2.0, 3.3, 9.0):
        bounds, r = tube.bounds_at(t), ref.sample(t)
        for b, xd, vd in zip(bounds.axes(), r.pos_enu_m, r.vel_enu_m_s):
            assert b.xi(xd) == pytest.approx(0.0, abs=1e-12)
            assert b.h(xd) * vd + b.partial_t(xd) == pytest.approx(0.0, abs=1e-9)  # d xi_d/dt = 0


def test_with_corridor_is_the_identity_without_one():
    from offboard.config.loading import load
    from offboard.control.outer_loop import Method

    params = load().outer_params(Method.ADAPTIVE)
    assert with_corridor(params, None, 3.0) is params
    assert not math.isnan(params.bounds.lower_m[0])


# ---- config -------------------------------------------------------------------------------------

CORRIDORS = Path(__file__).resolve().parent.parent / "configs" / "corridor.toml"
# its presets fly the paper's disturbances tripled; `squeeze`: a box narrowing onto the hover point
# at (0, 0, 1) from 0.8 m (x, y) / 0.555 m (z) to 200 mm / 105 mm from its nearest walls, which
# the disturbance pushes it towards (+x, +y, +z)


def load_with(preset: str = "squeeze", **tables):
    from offboard.config.loading import load

    return load(CORRIDORS, preset, tables)


def test_fixed_is_the_default_and_every_corridor_key_has_a_range():
    from offboard.config.loading import load
    from offboard.config.schema import RANGES, SCHEMA

    assert load().corridor is None
    numeric = [k for k, key in SCHEMA["corridor"].items() if key.kind in ("float", "vec3")]
    assert numeric and all(f"corridor.{k}" in RANGES for k in numeric)


@pytest.mark.parametrize(
    "tables, words",
    [
        ({"bounds": {"form": "paper"}}, "needs bounds.form = 'centered'"),
        ({"compensation": {"enabled": True}}, "with [compensation] is not supported"),
        ({"corridor": {"narrow_duration_s": 0.0}}, "needs a duration > 0"),
        ({"corridor": {"half_width_m": [3.9, 1.0, 0.75]}}, "its walls on x are [-4.100, 3.700] m, not inside bounds"),
        ({"corridor": {"center_m": [-0.2, -0.2, 0.78]}}, "the reference's z = 1.000 m is 86 mm from a wall"),
        ({"corridor": {"half_width_m": [1.0, 1.0, 0.2], "center_m": [0, 0, 1.0], "narrow_factor": 0.4}}, "too narrow"),
        ({"corridor": {"center_m": [1.5, 0, 1.0]}}, "initial_position_m: [0.0, 0.0, 1.0] is not inside the corridor"),
    ],
)
def test_corridors_that_cannot_be_flown_are_refused_by_name(tables, words):
    from offboard.command.errors import ConfigError

    with pytest.raises(ConfigError) as exc:
        load_with(**tables)
    assert words in str(exc.value)


def test_a_slower_outer_rate_needs_more_margin_from_the_moving_walls():
    """check_reference (the runner's --rate / --duration) checks the corridor too: at 25 Hz the
    barrier needs 127 mm from the z wall, which the squeeze brings to 105 mm of the hover point."""
    from offboard.command.errors import ConfigError
    from offboard.config.feasibility import check_reference

    cfg = load_with()
    check_reference(cfg, 40.0, 50.0)  # 104 mm needed at 50 Hz
    with pytest.raises(ConfigError, match="reference's z = 1.000 m is .* sampled loop needs 127 mm"):
        check_reference(cfg, 40.0, 25.0)


def test_the_tube_checks_its_half_width_against_the_barriers_margin():
    from offboard.command.errors import ConfigError

    tube = {"kind": "tube", "half_width_m": [2.0, 2.0, 0.5], "narrow_start_s": 5.0, "narrow_duration_s": 15.0}
    load_with("tube", corridor={**tube, "narrow_factor": 0.3})  # 150 mm in z: stable
    with pytest.raises(ConfigError, match="half width on z is 100 mm, too narrow"):
        load_with("tube", corridor={**tube, "narrow_factor": 0.2})


# ---- closed loop, in process ------------------------------------------------------------------


def distances_to_walls(record, corridor):
    """Per row and axis, the distance from the position to the nearer wall at the row's time, m
    (negative beyond a wall)."""
    import numpy as np

    from offboard.records.metrics import walls_of

    t = record.column("t")
    pos = np.stack([record.column(c) for c in ("x", "y", "z")], axis=1)
    lower, upper = walls_of(t, None, corridor)  # type: ignore[arg-type]
    return np.minimum(pos - lower, upper - pos), lower, upper


@pytest.mark.parametrize("method", ["adaptive", "non_adaptive"])
def test_a_corridor_narrowing_onto_a_disturbed_vehicle_is_never_crossed(method):
    """The box narrows from 0.8 m to 200 mm (x, y) and from 0.55 m to 105 mm (z) of the hover
    point while the paper's disturbances, tripled, push the vehicle towards those walls: no row
    is beyond a wall at its time, and the vehicle used the corridor (it was pushed closer to the
    upper z wall than its reference is)."""
    from offboard.control.outer_loop import Method
    from offboard.records.metrics import table2
    from sim.closed_loop import run

    cfg = load_with()
    assert cfg.plant.force_disturbance_n.bias == pytest.approx((0.48,) * 3)  # the paper's, tripled
    res = run(cfg, Method(method))
    assert not res.diverged, res.divergence_reason
    d, lower, upper = distances_to_walls(res.record, cfg.corridor)
    assert len(d) == 2501 and (d > 0.0).all()
    assert table2(res.record, cfg.bounds, corridor=cfg.corridor)["bound_violation"] is False
    # the walls did close in: 200 mm / 105 mm from the reference at the end, from 800 / 555 mm
    assert upper[-1] - (0.0, 0.0, 1.0) == pytest.approx((0.2, 0.2, 0.105), abs=1e-9)
    assert upper[0] - (0.0, 0.0, 1.0) == pytest.approx((0.8, 0.8, 0.555), abs=1e-9)
    # and the vehicle was pressed on the upper z wall, nearer than its reference (105 mm):
    # measured 102.0 mm (adaptive), 104.1 mm (non-adaptive); PD, without a barrier, 89.5 mm
    assert d[:, 2].min() < 0.105
    assert d[:, 2].min() > 0.095  # the barrier held it off


# ---- the runner -------------------------------------------------------------------------------


def test_the_runner_flies_and_failsafes_on_the_corridor_at_the_scenario_time():
    """The scenario's law gets the corridor's bounds at the scenario time, and a state inside the
    fixed [bounds] but beyond the corridor's wall at that time is the out-of-bounds failsafe."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from offboard.control.linalg import IDENTITY3
    from offboard.control.outer_loop import outer_step
    from offboard.conversions.thrust_model import ThrustModel
    from offboard.link.autopilot import PX4
    from offboard.link.modes import PX4_HOLD
    from offboard.link.setpoint import thrust_range
    from offboard.link.telemetry import AttitudeSample, PositionSample, VehicleState
    from offboard.runner import Fault, Phase, RunnerSettings, VehicleAtStart, make_plan
    from offboard.runner.flight import FlightControl
    from offboard.runner.journal import Journal

    def state(t_s, pos=(0.0, 0.0, 1.0)):
        return VehicleState(PositionSample(t_s, t_s, pos, (0.0,) * 3), AttitudeSample(t_s, t_s, IDENTITY3, (0.0,) * 3))

    cfg = load_with()
    settings = RunnerSettings.from_config(cfg, duration_s=20.0)
    model = ThrustModel(cfg.model.mass_kg, cfg.model.gravity_m_s2, 0.5)
    rng = thrust_range(model, cfg.limits.thrust_min_n, cfg.limits.thrust_max_n)
    airborne = VehicleAtStart((0.0, 0.0, 1.0), 0.0, True, PX4_HOLD, mav.MAV_LANDED_STATE_IN_AIR)
    seen: list[PositionBounds] = []

    def recording(st, ref, params, adaptive, dt):
        seen.append(params.bounds)
        return outer_step(st, ref, params, adaptive, dt)

    plan = make_plan(cfg, settings, PX4, airborne)
    fc = FlightControl(cfg, settings, plan, model, rng, recording, Journal(lambda: 0.0))
    assert fc.start(state(100.0))[0] is Phase.SCENARIO
    for t in (0.0, 7.5, 12.0):
        step = fc.step(state(100.0 + t, (0.1, 0.0, 1.0)), Phase.SCENARIO, 100.0 + t)
        assert step.fault is None and seen[-1] == cfg.corridor.bounds_at(t)
    assert seen[-1].axes()[0].moving and seen[-1].upper_m[0] < 0.8
    # x = 0.3 m: inside [bounds] and the corridor at t = 0 (upper wall 0.8 m), beyond it at 15 s (0.2 m)
    step = fc.step(state(115.0, (0.3, 0.0, 1.0)), Phase.SCENARIO, 115.0)
    assert step.fault is not None and step.fault.fault is Fault.OUT_OF_BOUNDS and "axis x" in step.fault.detail


@pytest.mark.timeout(120)
def test_offboard_sim_flies_a_moving_box_in_loopback(tmp_path):
    """`offboard sim` (PX4, lockstep) in a box that sways and narrows around the hover point: the
    flight completes, no row of flight.csv is beyond a wall at its time, and it matches the
    in-process study within 1 cm."""
    import json
    import subprocess
    import sys

    from offboard.config.loading import load
    from offboard.records.flight_log import scenario_record
    from offboard.records.record import Record

    cmd = [sys.executable, "-m", "offboard_cli", "sim", "--config", str(CORRIDORS), "--preset", "sway"]
    proc = subprocess.run(
        [*cmd, "--json", "out.json", "--quiet"], capture_output=True, text=True, cwd=tmp_path, timeout=100
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((tmp_path / "out.json").read_text())
    assert doc["outcome"] == "completed" and doc["scenario_cycles"] == 801
    flight, ref = doc["metrics"], doc["in_process"]
    assert flight["bound_violation"] is False and ref["bound_violation"] is False
    for axis in range(3):
        assert abs(flight["max_abs_position_m"][axis] - ref["max_abs_position_m"][axis]) < 0.01
    cfg = load(CORRIDORS, "sway")
    rec = scenario_record(Record.read_csv(tmp_path / doc["files"]["csv"]))
    d, lower, upper = distances_to_walls(rec, cfg.corridor)
    assert len(d) == 801 and (d > 0.0).all()
    assert (lower.max(axis=0) - lower.min(axis=0) > 0.15).all()  # the walls did move, every axis
    assert len(doc["files"]["plots"]) == 6  # position.png with the walls over time


@pytest.mark.slow
@pytest.mark.parametrize("method", ["adaptive", "non_adaptive", "pd"])
def test_the_papers_trajectory_in_a_narrowing_tube_is_never_crossed(method):
    """configs/corridor.toml [tube]: 50 s, the tube narrowing to 0.4 m (x, y) / 0.15 m (z) half
    width around the paper's trajectory, the disturbances tripled; every method stays inside at
    every row (PD has no barrier: its errors are simply smaller than the tube)."""
    from offboard.control.outer_loop import Method
    from offboard.records.metrics import table2
    from sim.closed_loop import run

    cfg = load_with("tube")
    res = run(cfg, Method(method))
    assert not res.diverged, res.divergence_reason
    d, lower, upper = distances_to_walls(res.record, cfg.corridor)
    assert len(d) == 5001 and (d > 0.0).all()
    assert (0.5 * (upper[-1] - lower[-1])) == pytest.approx((0.4, 0.4, 0.15), abs=1e-9)
    assert d[res.record.column("t") >= 20.0].min() > 0.1  # measured: 150.0 (Method 1), 148.9, 134.5 mm (PD), z
    assert table2(res.record, cfg.bounds, corridor=cfg.corridor)["bound_violation"] is False
