"""The inner attitude law on SO(3): erratum 3 (feed-forward sign), the two error forms, the
domain guard, and the torque-disturbance estimate."""

import math

import pytest

from offboard.config.plant_params import PlantParams, SinusoidalDisturbance
from offboard.control.attitude import (
    AttitudeAdaptiveState,
    AttitudeErrorForm,
    AttitudeParams,
    attitude_error,
    attitude_law,
)
from offboard.control.linalg import IDENTITY3, cross, mat_T_mul, mat_vec, rodrigues, trace, vee
from offboard.control.types import AttitudeThrustCommand, RobustForm, RotationalState
from offboard.conversions.frames import matrix_from_euler_zyx
from sim.dynamics import rk4_step

J = (0.006, 0.01, 0.01)
PLANT = PlantParams(1.6, J, (0.0, 0.0, 0.0), 9.8)  # truth = model here
GAINS = AttitudeParams(J, (4.0, 4.0, 4.0), (0.2, 0.3, 0.3), 0.0, 0.001, AttitudeErrorForm.SQRT, RobustForm.PER_AXIS)


def R_d(t):
    """A reference that rolls and yaws at once, so w x (R^T R_d w_d) is not zero."""
    return matrix_from_euler_zyx(0.3 * math.sin(2.0 * t), 0.2 * math.sin(1.3 * t), 0.8 * t)


def body_rate(t, h=1e-5):
    """w_d = vee(R_d^T dR_d/dt) by central differences, and its derivative."""

    def w(tt):
        A, B = R_d(tt - h), R_d(tt + h)
        dR = tuple((b - a) / (2 * h) for a, b in zip(A, B))
        W = mat_T_mul(R_d(tt), dR)
        return vee(tuple(0.5 * (W[i] - W[3 * (i % 3) + i // 3]) for i in range(9)))

    w0, wp, wm = w(t), w(t + h), w(t - h)
    return w0, tuple((a - b) / (2 * h) for a, b in zip(wp, wm))


def track(printed_sign: bool, seconds=3.0, dt=0.001):
    w0, _ = body_rate(0.0)
    x = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *R_d(0.0), *w0)
    adaptive = AttitudeAdaptiveState()
    worst = 0.0
    for k in range(int(seconds / dt)):
        t = k * dt
        wd, wdd = body_rate(t)
        cmd = AttitudeThrustCommand(0.0, R_d(t), wd, wdd)
        R, w = x[6:15], x[15:18]
        out = attitude_law(RotationalState(R, w), cmd, GAINS, adaptive, dt)
        tau = out.torque_flu_n_m
        if printed_sign:  # the paper's "- J(R^T R_d wdot_d - w x R^T R_d w_d)"
            Rt_Rd = mat_T_mul(R, cmd.R_enu_from_flu_d)
            ff_a, ff_w = mat_vec(Rt_Rd, wdd), mat_vec(Rt_Rd, wd)
            wx = cross(w, ff_w)
            tau = tuple(tau[i] - 2 * J[i] * (ff_a[i] - wx[i]) for i in range(3))
        x = rk4_step(t, x, (0.0, *tau), dt, PLANT)
        err = math.acos(max(-1.0, min(1.0, 0.5 * (trace(mat_T_mul(R_d(t + dt), x[6:15])) - 1.0))))
        worst = max(worst, err)
    return worst


def test_erratum3_corrected_feed_forward_tracks_a_rotating_reference_and_the_printed_sign_does_not():
    corrected = track(printed_sign=False)
    printed = track(printed_sign=True)
    assert corrected < 2e-3  # rad: starting on the reference it stays there
    assert printed > 50 * corrected


def test_error_forms_small_angle_and_their_exact_shapes():
    for angle in (1e-3, 0.3, 1.5, 2.5):
        R = rodrigues((1.0, 0.0, 0.0), angle)
        e_paper, bad = attitude_error(R, IDENTITY3, AttitudeErrorForm.PAPER)
        e_sqrt, _ = attitude_error(R, IDENTITY3, AttitudeErrorForm.SQRT)
        assert not bad
        assert e_paper[0] == pytest.approx(0.5 * math.tan(angle / 2))
        assert e_sqrt[0] == pytest.approx(math.sin(angle / 2))
        assert e_paper[1] == pytest.approx(0.0, abs=1e-15) and e_sqrt[2] == pytest.approx(0.0, abs=1e-15)


def test_180_degree_error_is_flagged_never_nan():
    R = rodrigues((0.0, 0.0, 1.0), math.pi)
    cmd = AttitudeThrustCommand(10.0, IDENTITY3)
    for form in AttitudeErrorForm:
        out = attitude_law(
            RotationalState(R, (0.0, 0.0, 0.0)), cmd, AttitudeParams(error_form=form), AttitudeAdaptiveState(), 0.001
        )
        assert out.out_of_domain
        assert all(math.isfinite(v) for v in out.torque_flu_n_m)


def test_paper_bound_estimate_law_grows_with_rate_error():
    p = AttitudeParams(J, (1, 1, 1), (1, 1, 1), adapt_lambda=0.5, adapt_sigma=0.01, robust_form=RobustForm.NORM)
    out = attitude_law(
        RotationalState(IDENTITY3, (0.3, 0.0, -0.4)), AttitudeThrustCommand(1.0), p, AttitudeAdaptiveState(), 0.01
    )
    n = 0.5 + 0.01
    assert out.adaptive.eta_hat_n_m == pytest.approx((0.01 * 0.5 * 0.09 / n, 0.0, 0.01 * 0.5 * 0.16 / n))


def hold_level_against(torque_bias, gain, seconds=6.0, dt=0.001):
    plant = PlantParams(
        1.6, J, (0.0, 0.0, 0.0), 9.8, torque_disturbance_n_m=SinusoidalDisturbance(torque_bias, (0.0, 0.0, 0.0))
    )
    p = AttitudeParams(
        J,
        (4.0, 4.0, 4.0),
        (0.2, 0.3, 0.3),
        0.0,
        0.001,
        AttitudeErrorForm.SQRT,
        RobustForm.PER_AXIS,
        (gain,) * 3,
        20.0,
        0.05,
    )
    x = (0.0,) * 6 + IDENTITY3 + (0.0, 0.0, 0.0)
    adaptive = AttitudeAdaptiveState()
    cmd = AttitudeThrustCommand(0.0, IDENTITY3)
    for k in range(int(seconds / dt)):
        out = attitude_law(RotationalState(x[6:15], x[15:18]), cmd, p, adaptive, dt)
        adaptive = out.adaptive
        x = rk4_step(k * dt, x, (0.0, *out.torque_flu_n_m), dt, plant)
    e, _ = attitude_error(x[6:15], IDENTITY3, AttitudeErrorForm.SQRT)
    return e, adaptive.torque_hat_n_m


def test_torque_disturbance_estimate_removes_a_constant_torque():
    bias = (0.002, -0.001, 0.003)
    e_off, _ = hold_level_against(bias, 0.0)
    e_on, hat = hold_level_against(bias, 2.0)
    assert max(abs(v) for v in e_off) > 2e-4  # bias / K3 remains without the estimate
    assert max(abs(v) for v in e_on) < 1e-6
    assert hat == pytest.approx(bias, abs=1e-6)


def test_torque_estimate_is_held_during_a_large_attitude_error():
    p = AttitudeParams(
        J,
        (4.0, 4.0, 4.0),
        (0.2, 0.3, 0.3),
        0.0,
        0.001,
        AttitudeErrorForm.SQRT,
        RobustForm.PER_AXIS,
        (2.0, 2.0, 2.0),
        20.0,
        0.05,
        disturbance_freeze_error=0.05,
    )
    cmd = AttitudeThrustCommand(10.0, IDENTITY3)
    big = attitude_law(
        RotationalState(rodrigues((1.0, 0.0, 0.0), 0.3), (0.0, 0.0, 0.0)), cmd, p, AttitudeAdaptiveState(), 0.001
    )
    assert big.adaptive.torque_hat_n_m == (0.0, 0.0, 0.0)  # |e_R| = sin(0.15) > 0.05: held
    small = attitude_law(
        RotationalState(rodrigues((1.0, 0.0, 0.0), 0.05), (0.0, 0.0, 0.0)), cmd, p, AttitudeAdaptiveState(), 0.001
    )
    assert small.adaptive.torque_hat_n_m[0] == pytest.approx(0.001 * 2.0 * 20.0 * math.sin(0.025))
