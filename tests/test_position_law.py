"""The outer position laws: errata 4, 5 and 6, the analytic dot(alpha), and the disturbance
estimate's exact cancellation of a constant disturbance."""

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_printed import printed_thrust_n

from offboard.control.barrier import PositionBounds
from offboard.control.outer_loop import Method, OuterParams, outer_step
from offboard.control.position import (
    BacksteppingParams,
    NominalModel,
    PDParams,
    PositionAdaptiveState,
    backstepping_law,
    integrate_adaptive,
)
from offboard.control.thrust_attitude import ThrustLimits
from offboard.control.types import ReferenceSample, RobustForm, TranslationalState
from offboard.reference.trajectory import PaperTrajectory

BOUNDS = PositionBounds((-2.2, -2.2, -2.2), (2.2, 2.2, 2.2))
MODEL = NominalModel(2.0, (0.0005, 0.0005, 0.0005), 9.8)
GAINS = BacksteppingParams(k1=(5.0, 5.0, 2.0), k2=(2.0, 2.0, 2.0), adapt_lambda=0.0)
REF = PaperTrajectory()


def alpha_of(pos, t, params=GAINS):
    """The virtual control alpha = H^-1 (dot(xi_d) - K1 eps1), recomputed independently."""
    ref = REF.sample(t)
    out = []
    for i, b in enumerate(BOUNDS.axes()):
        dxi_d = b.h(ref.pos_enu_m[i]) * ref.vel_enu_m_s[i]
        e1 = b.xi(pos[i]) - b.xi(ref.pos_enu_m[i])
        out.append((dxi_d - params.k1[i] * e1) / b.h(pos[i]))
    return out


def lyapunov_rate(state, t, accel_cmd):
    """dV/dt of V = eps1'eps1/2 + eps2'eps2/2 for the ideal plant a = a_cmd - g - A v / m,
    with dot(alpha) by central differences along the motion."""
    ref = REF.sample(t)
    p, v = state.pos_enu_m, state.vel_enu_m_s
    h = 1e-6
    ap = alpha_of([p[i] + h * v[i] for i in range(3)], t + h)
    am = alpha_of([p[i] - h * v[i] for i in range(3)], t - h)
    alpha = alpha_of(p, t)
    total = 0.0
    for i, b in enumerate(BOUNDS.axes()):
        e1 = b.xi(p[i]) - b.xi(ref.pos_enu_m[i])
        de1 = b.h(p[i]) * v[i] - b.h(ref.pos_enu_m[i]) * ref.vel_enu_m_s[i]
        e2 = v[i] - alpha[i]
        a = accel_cmd[i] - (MODEL.gravity_m_s2 if i == 2 else 0.0) - MODEL.drag_kg_s[i] * v[i] / MODEL.mass_kg
        de2 = a - (ap[i] - am[i]) / (2 * h)
        total += e1 * de1 + e2 * de2
    return total


def random_state(rng):
    return TranslationalState(
        tuple(rng.uniform(-1.8, 1.8) for _ in range(3)), tuple(rng.uniform(-1.0, 1.0) for _ in range(3))
    )


def test_erratum4_the_law_makes_dV_exactly_negative_definite_and_the_printed_form_does_not():
    rng = random.Random(4)
    printed_fails = 0
    for _ in range(50):
        state, t = random_state(rng), rng.uniform(0, 20)
        out = backstepping_law(state, REF.sample(t), BOUNDS, MODEL, GAINS, PositionAdaptiveState())
        expected = -sum(GAINS.k1[i] * out.eps1[i] ** 2 + GAINS.k2[i] * out.eps2[i] ** 2 for i in range(3))
        assert lyapunov_rate(state, t, out.accel_cmd_enu_m_s2) == pytest.approx(expected, rel=1e-5, abs=1e-7)
        # the printed nu_p has - K1 eps1 where - H eps1 belongs
        axes = BOUNDS.axes()
        printed = [
            out.accel_cmd_enu_m_s2[i] + (axes[i].h(state.pos_enu_m[i]) - GAINS.k1[i]) * out.eps1[i] for i in range(3)
        ]
        if lyapunov_rate(state, t, printed) != pytest.approx(expected, rel=1e-3, abs=1e-6):
            printed_fails += 1
    assert printed_fails >= 45


def test_erratum6_hover_thrust_is_m_g_not_m_squared_g():
    params = OuterParams(Method.ADAPTIVE, BOUNDS, MODEL, GAINS, PDParams(), ThrustLimits())
    state = TranslationalState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    cmd, _, diag = outer_step(state, ReferenceSample((0.0, 0.0, 0.0)), params, PositionAdaptiveState(), 0.01)
    assert cmd.thrust_n == pytest.approx(MODEL.mass_kg * MODEL.gravity_m_s2)
    nu_p = [MODEL.mass_kg * a for a in diag.accel_cmd_enu_m_s2]  # the paper's nu_p = m(...)
    assert printed_thrust_n(MODEL.mass_kg, nu_p) == pytest.approx(MODEL.mass_kg**2 * MODEL.gravity_m_s2)
    assert printed_thrust_n(MODEL.mass_kg, nu_p) != pytest.approx(cmd.thrust_n)


def robust_term(form, eps2_target, eta):
    """The robust term the law applies, read off the law: accel(eta = 0) - accel(eta)."""
    # choose a state with velocity v = alpha + eps2 at a point on the reference
    t = 1.0
    ref = REF.sample(t)
    pos = tuple(p + 0.1 for p in ref.pos_enu_m)
    alpha = alpha_of(pos, t)
    state = TranslationalState(pos, tuple(alpha[i] + eps2_target[i] for i in range(3)))
    p = BacksteppingParams(GAINS.k1, GAINS.k2, 0.0, 0.001, form)
    a0 = backstepping_law(state, ref, BOUNDS, MODEL, p, PositionAdaptiveState())
    a1 = backstepping_law(state, ref, BOUNDS, MODEL, p, PositionAdaptiveState(eta))
    return [a0.accel_cmd_enu_m_s2[i] - a1.accel_cmd_enu_m_s2[i] for i in range(3)], a0.eps2


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    st.lists(st.floats(0.0, 2.0), min_size=3, max_size=3),
    st.lists(st.floats(-1, 1), min_size=3, max_size=3),
)
def test_erratum5_per_axis_robust_term_bounds_every_axis(eps2, eta, unit):
    """Sum_i (Delta_i - r_i) eps_i <= sigma sum eta_i for any |Delta_i| <= eta_i: the per-axis
    Lyapunov inequality."""
    r, e = robust_term(RobustForm.PER_AXIS, eps2, tuple(eta))
    delta = [unit[i] * eta[i] for i in range(3)]
    assert sum((delta[i] - r[i]) * e[i] for i in range(3)) <= 0.001 * sum(eta) + 1e-9


def test_erratum5_the_norm_form_does_not_bound_a_per_axis_disturbance():
    eta = (1.0, 1.0, 1.0)
    r, e = robust_term(RobustForm.NORM, (10.0, 0.01, 0.0), eta)
    delta = [math.copysign(eta[i], e[i]) for i in range(3)]
    assert sum((delta[i] - r[i]) * e[i] for i in range(3)) > 0.001 * sum(eta)


def test_adaptive_law_is_the_papers_per_axis_and_only_grows():
    t = 2.0
    out = backstepping_law(
        random_state(random.Random(1)),
        REF.sample(t),
        BOUNDS,
        MODEL,
        BacksteppingParams(adapt_lambda=0.5, adapt_sigma=0.01),
        PositionAdaptiveState(),
    )
    for i in range(3):
        assert out.eta_rate[i] == pytest.approx(0.5 * out.eps2[i] ** 2 / (abs(out.eps2[i]) + 0.01))
        assert out.eta_rate[i] >= 0


def fly_point_mass(disturbance_gain, disturbance_m_s2=(0.3, -0.2, 0.5), seconds=20.0):
    """The ideal translational plant (model = truth) with a constant disturbance, outer law at
    100 Hz, explicit Euler at 1 kHz; returns (final position error, final estimate)."""
    params = BacksteppingParams(
        (2.0, 2.0, 2.0), (4.0, 4.0, 4.0), 0.0, 0.001, RobustForm.PER_AXIS, (disturbance_gain,) * 3, 5.0
    )
    ref = REF
    p, v = [0.0, 1.5, 0.0], [1.0, 0.0, 0.1]  # on the reference at t = 0
    adaptive = PositionAdaptiveState()
    for k in range(int(seconds * 100)):
        t = k * 0.01
        out = backstepping_law(TranslationalState(tuple(p), tuple(v)), ref.sample(t), BOUNDS, MODEL, params, adaptive)
        adaptive = integrate_adaptive(adaptive, out, 0.01, 5.0, freeze_disturbance=False)
        for _ in range(10):
            for i in range(3):
                a = (
                    out.accel_cmd_enu_m_s2[i]
                    - (9.8 if i == 2 else 0.0)
                    - MODEL.drag_kg_s[i] * v[i] / MODEL.mass_kg
                    + disturbance_m_s2[i]
                )
                p[i] += 0.001 * v[i]
                v[i] += 0.001 * a
    r = ref.sample(seconds).pos_enu_m
    return [p[i] - r[i] for i in range(3)], adaptive.disturbance_hat_m_s2


def test_disturbance_estimate_cancels_a_constant_disturbance():
    err_off, _ = fly_point_mass(0.0)
    err_on, d_hat = fly_point_mass(20.0)
    assert max(abs(e) for e in err_off) > 0.02  # without it, Delta / (K1 K2 + H^2) remains
    assert max(abs(e) for e in err_on) < 1e-4
    assert d_hat == pytest.approx((0.3, -0.2, 0.5), abs=2e-3)


def test_disturbance_estimate_is_projected_and_frozen():
    from offboard.control.position import PositionLawOutput

    out = PositionLawOutput((0, 0, 9.8), disturbance_rate=(1e3, -1e3, 1.0))
    a = integrate_adaptive(PositionAdaptiveState(), out, 0.01, 2.0, freeze_disturbance=False)
    assert a.disturbance_hat_m_s2 == pytest.approx((2.0, -2.0, 0.01))
    b = integrate_adaptive(a, out, 0.01, 2.0, freeze_disturbance=True)
    assert b.disturbance_hat_m_s2 == a.disturbance_hat_m_s2


def test_method2_ignores_adaptive_state_and_method3_is_pd():
    state = TranslationalState((0.1, 0.2, 0.3), (0.0, 0.0, 0.0))
    ref = ReferenceSample((0.0, 0.0, 0.0))
    p2 = OuterParams(Method.NON_ADAPTIVE, BOUNDS, MODEL, GAINS, PDParams(), ThrustLimits())
    c_a, ad_a, _ = outer_step(state, ref, p2, PositionAdaptiveState((5.0, 5.0, 5.0), (1.0, 1.0, 1.0)), 0.01)
    c_b, _, _ = outer_step(state, ref, p2, PositionAdaptiveState(), 0.01)
    assert c_a.thrust_n == pytest.approx(c_b.thrust_n)
    assert ad_a == PositionAdaptiveState()
    pd = PDParams((3.0, 3.0, 3.0), (1.0, 1.0, 1.0))
    p3 = OuterParams(Method.PD, BOUNDS, MODEL, GAINS, pd, ThrustLimits())
    _, _, diag = outer_step(state, ref, p3, PositionAdaptiveState(), 0.01)
    assert diag.accel_cmd_enu_m_s2 == pytest.approx((-0.3, -0.6, 9.8 - 0.9))


def test_outer_step_reports_out_of_bounds():
    from offboard.control.barrier import OutOfBoundsError

    params = OuterParams(Method.ADAPTIVE, BOUNDS, MODEL, GAINS, PDParams(), ThrustLimits())
    with pytest.raises(OutOfBoundsError):
        outer_step(
            TranslationalState((2.3, 0.0, 0.0), (0.0, 0.0, 0.0)),
            ReferenceSample((0.0, 0.0, 0.0)),
            params,
            PositionAdaptiveState(),
            0.01,
        )
