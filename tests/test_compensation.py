"""The compensated outer loop (offboard/control/compensation.py): the autopilot model's exactness,
the predictor, the rate feed-forward, and in closed loop with the identified PX4 SIH inner loop:
tracking, stability at higher gains, and the barrier holding with the lag in the loop."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.config.types import Config
from offboard.control.barrier_margin import AxisLoop, least_margin_with_disturbance_m
from offboard.control.compensation import (
    AutopilotModel,
    ChannelLag,
    CompensatedOuterLoop,
    CompensationParams,
    VelocityConsistency,
)
from offboard.control.linalg import mat_T_mul
from offboard.control.outer_loop import Method, outer_step
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import TranslationalState
from sim.airframe import Airframe, AirframeRates
from sim.closed_loop import identified_inner_loop, initial_plant_state, run
from sim.estimate_velocity import replay_recorded_estimate

PX4 = "configs/px4-sih.toml"
ARDUPILOT = "configs/ardupilot-sitl.toml"
PREDICTED = "figure-eight-predicted"
NO_ESTIMATE_ERROR = {"estimate_error_horizontal_m": 0.0, "estimate_error_vertical_m": 0.0}
TAU, T = 0.1, 0.15


def params(**kw) -> CompensationParams:
    return CompensationParams(ChannelLag(TAU, T), ChannelLag(0.0, 0.05), **kw)


def test_model_is_a_delayed_first_order_lag_exactly():
    """A step of the command at t = 0 reaches a at t = tau, then a = u (1 - exp(-(t - tau)/T))."""
    m = AutopilotModel(params(), 0.0, (0.0, 0.0, 0.0))
    m.record(0.0, (1.0, 0.0, 0.0))
    for t in (0.05, 0.1, 0.2, 0.4, 1.0):
        m.advance(t)
        want = 0.0 if t <= TAU else 1.0 - math.exp(-(t - TAU) / T)
        assert m.accel[0] == pytest.approx(want, abs=1e-12)


def test_prediction_matches_the_analytic_motion_under_a_constant_command():
    """Steady a = u = 0.5 m/s^2 along x, no drag: over the delay x moves by v tau + u tau^2 / 2."""
    cfg = config.load(PX4, PREDICTED, {"model": {"drag_kg_s": [0.0, 0.0, 0.0]}})
    p = cfg.outer_params(Method.ADAPTIVE)
    m = AutopilotModel(params(), 0.0, (0.5, 0.0, 9.80665))
    state = TranslationalState((0.1, 0.0, 2.0), (0.3, 0.0, 0.0))
    pred = m.predict(state, p, (0.0, 0.0, 0.0), (TAU, TAU, 0.0))
    assert pred.pos_enu_m[0] == pytest.approx(0.1 + 0.3 * TAU + 0.5 * 0.5 * TAU**2, abs=1e-12)
    assert pred.vel_enu_m_s[0] == pytest.approx(0.3 + 0.5 * TAU, abs=1e-12)
    assert pred.pos_enu_m[2] == pytest.approx(2.0, abs=1e-12)  # thrust = weight: no vertical motion


def test_inactive_is_outer_step_bit_for_bit():
    cfg = config.load(PX4, PREDICTED)
    p = cfg.outer_params(Method.ADAPTIVE)
    loop = CompensatedOuterLoop(params(), 0.0)
    adaptive = a2 = PositionAdaptiveState()
    rng = np.random.default_rng(3)
    for k in range(50):
        t = 0.01 * k
        st = TranslationalState(tuple(rng.uniform(-0.5, 0.5, 3) + (0, 0, 2)), tuple(rng.uniform(-1, 1, 3)))
        c1, adaptive, d1 = loop.step(t, st, cfg.reference.sample, p, adaptive, 0.01, active=False)
        c2, a2, d2 = outer_step(st, cfg.reference.sample(t), p, a2, 0.01)
        assert (c1, adaptive, d1) == (c2, a2, d2)


def test_rate_feedforward_is_the_rate_of_the_commanded_attitude():
    """Flying the figure-eight in closed loop through the identified ArduPilot SITL loop (which
    follows the feed-forward, as ArduPilot's input shaping does) in calm air, the feed-forward of
    each cycle (the reference's part of the command's rate: differential flatness) is the rate at
    which the commanded attitude actually turns from that cycle to the next, in every body axis:
    the difference's RMS is under a tenth of the rate's (a wrong frame or sign would give a
    difference as large as the rate)."""
    ff = {"enabled": True, "invert_lag": False, "rate_feedforward": True}
    still = {"force_disturbance_bias_n": [0.0, 0.0, 0.0], "force_disturbance_amplitude_n": [0.0, 0.0, 0.0]}
    cfg = config.load(ARDUPILOT, PREDICTED, calm(compensation=ff, plant=still))
    p = cfg.outer_params(Method.ADAPTIVE)
    airframe = Airframe(cfg.plant, cfg.attitude, AirframeRates(1000.0, 1000.0), initial_plant_state(cfg), 0.0,
                        identified_inner_loop(cfg))  # fmt: skip
    loop = CompensatedOuterLoop(cfg.compensation, 0.0)
    adaptive = PositionAdaptiveState()
    dt = 0.01
    cmds = []
    for k in range(1500):
        s = airframe.state
        cmd, adaptive, _ = loop.step(k * dt, TranslationalState(s.pos_enu_m, s.vel_enu_m_s), cfg.reference.sample, p,
                                     adaptive, dt)  # fmt: skip
        cmds.append(cmd)
        airframe.advance(cmd, dt)
    actual, fed = [], []
    for c0, c1 in zip(cmds[500:], cmds[501:]):
        M = mat_T_mul(c0.R_enu_from_flu_d, c1.R_enu_from_flu_d)
        actual.append(((M[7] - M[5]) / (2 * dt), (M[2] - M[6]) / (2 * dt), (M[3] - M[1]) / (2 * dt)))
        fed.append([(a + b) / 2 for a, b in zip(c0.rate_flu_rad_s_d, c1.rate_flu_rad_s_d)])
    actual_rad_s, fed_rad_s = np.array(actual), np.array(fed)
    rms = float(np.sqrt(np.mean(actual_rad_s**2)))
    miss = float(np.sqrt(np.mean((actual_rad_s - fed_rad_s) ** 2)))
    assert rms > 0.004  # the figure-eight does turn the thrust direction (0.0056 rad/s RMS)
    print(f"feed-forward vs the commands own rate: RMS {rms:.4f} rad/s, difference {miss:.5f}")
    assert miss < 0.1 * rms, (miss, rms)


def rms_mm(cfg: Config) -> float:
    r = run(cfg, Method.ADAPTIVE)
    assert not r.diverged, r.divergence_reason
    rec = r.record
    t = rec.column("t")
    e = np.stack([rec.column(c) - rec.column(c + "_d") for c in "xyz"], 1)[t >= 10.0]
    return 1e3 * math.sqrt(np.mean(np.sum(e * e, 1)))


def calm(**extra) -> dict:
    """The PX4 SIH predicted preset in-process (its identified inner loop), no estimate error."""
    over: dict = {"vehicle": dict(NO_ESTIMATE_ERROR), "scenario": {"duration_s": 30.0}}
    for section, table in extra.items():
        over.setdefault(section, {}).update(table)
    return over


def test_compensation_tracks_better_through_the_identified_px4_loop():
    """No disturbance: the lag costs the plain law most of its error; compensation removes most."""
    still = {"force_disturbance_bias_n": [0.0, 0.0, 0.0], "force_disturbance_amplitude_n": [0.0, 0.0, 0.0]}
    plain = rms_mm(config.load(PX4, PREDICTED, calm(plant=still)))
    compensated = rms_mm(config.load(PX4, PREDICTED, calm(plant=still, compensation={"enabled": True})))
    assert compensated < plain / 2.0, (plain, compensated)


def test_compensation_keeps_higher_gains_stable():
    """Gains that the 250 ms of delay and lag make oscillate grow no error with compensation. The
    config refuses them for the plain law (the barrier margin's sampled model, with the identified
    loop in it, is unstable everywhere); the test flies that loop anyway to show why."""
    gains = {"k1": [4.0, 4.0, 5.0], "k2": [6.0, 6.0, 8.0]}
    with pytest.raises(ConfigError, match="sampled loop on x is stable nowhere"):
        config.load(PX4, PREDICTED, calm(position=gains))
    compensated_cfg = config.load(PX4, PREDICTED, calm(position=gains, compensation={"enabled": True}))
    plain = rms_mm(replace(compensated_cfg, compensation=None))
    compensated = rms_mm(compensated_cfg)
    assert compensated < plain / 2.0, (plain, compensated)


def test_the_barrier_holds_against_a_bound_with_the_lag_in_the_loop():
    """The figure-eight pushed to 1.05 times the compensated loop's computed margin from the x
    upper bound (2.5 m; the margin of offboard/control/barrier_margin.py for the compensated
    preset's gains, 106 mm for stability and 113 mm under the disturbance's bound), the
    paper-style disturbance tripled (0.45 N bias, 0.15 N sinusoid; the disturbance bound set to
    its peak over the true mass, and the tilt limit raised from 30 to 45 deg so that the law's
    answer to that bound fits in it, as the guarantee requires): the compensated loop crosses no
    bound. The plain law with the recorded flights'
    gains is refused there by the config (its margin, with PX4's identified loop in it, is 434 mm)
    and, flown anyway, crosses on the first approach: the lag overshoots the barrier."""
    disturbance = {"force_disturbance_bias_n": [0.45, -0.3, 0.0], "force_disturbance_amplitude_n": [0.15, 0.15, 0.0]}
    base = config.load(PX4, "figure-eight-compensated", calm())
    bs, mass = base.backstepping, base.plant.mass_kg
    bound = [
        (abs(b) + abs(a)) / mass
        for b, a in zip(disturbance["force_disturbance_bias_n"], disturbance["force_disturbance_amplitude_n"])
    ]
    loop = AxisLoop(bs.k1[0], bs.k2[0], 0.01, bs.cross_weight)
    margin_m = 1.05 * least_margin_with_disturbance_m(base.bounds.axes()[0], loop, True, bound[0])
    push = {"trajectory": {"center_m": [2.5 - 1.5 - margin_m, 0.0, 2.0]}, "plant": disturbance}
    push["limits"] = {"disturbance_bound_m_s2": bound, "max_tilt_deg": 45.0}  # room for the law's answer to it
    comp_cfg = config.load(PX4, "figure-eight-compensated", calm(**push))
    with pytest.raises(ConfigError, match="stable only from 434 mm"):
        config.load(PX4, PREDICTED, calm(**push))
    gentle = config.load(PX4, PREDICTED).backstepping
    plain = run(replace(comp_cfg, compensation=None, backstepping=gentle), Method.ADAPTIVE)
    assert plain.diverged and "outside" in plain.divergence_reason
    comp = run(comp_cfg, Method.ADAPTIVE)
    assert not comp.diverged, comp.divergence_reason
    x = comp.record.column("x")
    assert x.max() < 2.5
    assert x.max() > 2.5 - margin_m - 0.05  # it did get close: the test pushes the bound


def test_config_refuses_compensation_without_a_model_and_double_lead():
    with pytest.raises(ConfigError, match="inner_loop"):
        config.load(PX4, "figure-eight", {"compensation": {"enabled": True}})
    with pytest.raises(ConfigError, match="choose one"):
        config.load(PX4, PREDICTED, {"compensation": {"enabled": True, "rate_feedforward": True}})


def fly_in_process(cfg: Config, seconds: float) -> tuple[PositionAdaptiveState, float]:
    """(the adaptive state at the end, RMS z error over the last half, m) of the plain loop."""
    p = cfg.outer_params(Method.ADAPTIVE)
    airframe = Airframe(cfg.plant, cfg.attitude, AirframeRates(1000.0, 1000.0), initial_plant_state(cfg), 0.0,
                        identified_inner_loop(cfg))  # fmt: skip
    adaptive, dt, errors = PositionAdaptiveState(), 0.01, []
    n = int(seconds / dt)
    for k in range(n):
        s = airframe.state
        ref = cfg.reference.sample(k * dt)
        cmd, adaptive, _ = outer_step(TranslationalState(s.pos_enu_m, s.vel_enu_m_s), ref, p, adaptive, dt)
        if k > n // 2:
            errors.append(s.pos_enu_m[2] - ref.pos_enu_m[2])
        airframe.advance(cmd, dt)
    return adaptive, math.sqrt(float(np.mean(np.square(errors))))


def test_the_hover_thrust_is_learnt_online():
    """ArduPilot SITL's identified loop (hover at 0.369 of 81.7 N, where the controller's 3 kg
    believe in 0.360) and no vertical disturbance estimate: without the estimate z sags by
    centimetres; with it the thrust effectiveness converges to the identified curve's at hover
    (an acceleration per unit command: the vehicle's mass cancels) and the sag goes."""
    base = {"vehicle": dict(NO_ESTIMATE_ERROR)}
    cfg = config.load("configs/ardupilot-sitl.toml", PREDICTED, {**base, "position": {"disturbance_gain": [2, 2, 0]}})
    _, sag = fly_in_process(cfg, 30.0)
    learn = {"disturbance_gain": [2, 2, 0], "thrust_gain": 0.02}
    cfg = config.load("configs/ardupilot-sitl.toml", PREDICTED, {**base, "position": learn})
    adaptive, err = fly_in_process(cfg, 30.0)
    il = cfg.tables["inner_loop"]
    thrust_n = 3.0 * 9.80665  # the weight the model believes in, and the acceleration the curve gives for it
    given_m_s2 = il["thrust_accel_per_norm_m_s2"] * (thrust_n / 81.7 - il["hover_thrust_norm"]) + 9.80665
    true_scale = given_m_s2 / 9.80665
    assert sag > 0.02
    assert err < 0.1 * sag
    assert adaptive.thrust_scale_hat == pytest.approx(true_scale, rel=0.01)
    with pytest.raises(ConfigError, match="drift against each other"):
        config.load("configs/ardupilot-sitl.toml", PREDICTED, {"position": {"thrust_gain": 0.02}})


def test_velocity_consistency_removes_a_velocity_bias_and_passes_real_motion():
    """A vehicle at 0.5 m/s whose velocity estimate reads 0.05 m/s high: after a few time
    constants the corrected velocity is the position's derivative; a real change of velocity is
    passed at once (it is in both the velocity and the position's derivative)."""
    f = VelocityConsistency(2.0)
    dt, v_true, bias = 0.01, 0.5, 0.05
    for k in range(2000):  # 20 s, ten time constants
        out = f.correct(k * dt, TranslationalState((v_true * k * dt, 0.0, 2.0), (v_true + bias, 0.0, 0.0)))
    assert out.vel_enu_m_s[0] == pytest.approx(v_true, abs=1e-4)
    t, x = 2000 * dt, v_true * 2000 * dt
    out = f.correct(t, TranslationalState((x, 0.0, 2.0), (1.0 + bias, 0.0, 0.0)))  # the vehicle speeds up
    assert out.vel_enu_m_s[0] == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("flight", ["runner-figure-eight", "native-figure-eight"])
def test_the_recorded_px4_estimate_errors_replayed_meet_a_third_of_px4s_own_controller(flight):
    """The most direct forecast we have for a real PX4 SIH: each recorded flight's own estimate
    error (position and velocity, from its second link) replayed into the in-process loop through
    PX4 SIH's identified inner loop. The controller of the recorded flights reproduces the
    recorded figure this way (349 mm for the runner flight's 347, tests/test_estimate_velocity.py);
    the compensated preset stays under a third of PX4's own position controller's 408 mm, and
    would not without the velocity's complementary filter (measured: 116 and 109 mm with a 5 s
    crossover, 32 to 50 mm at 0.1 to 0.5 s; 0.25 s in the preset)."""
    cfg = config.load(PX4, "figure-eight-compensated")
    rms_m, _ = replay_recorded_estimate(cfg, Path("tests/data/px4-sih") / flight)
    assert rms_m <= 0.135
    plain_m, _ = replay_recorded_estimate(config.load(PX4, PREDICTED), Path("tests/data/px4-sih") / flight)
    assert rms_m < plain_m / 3.0
