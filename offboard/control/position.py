"""Outer-loop position laws: the paper's adaptive backstepping law on the barrier-transformed
position (Method 1), the same law with adaptation off (Method 2), and a PD baseline (Method 3).

Model (the paper's position dynamics, world ENU, per unit mass):

    ddot(zeta) = -(1/m) A dot(zeta) - g + (1/m) R e3 U1 + Delta_p

Backstepping on the transformed coordinate xi = T(zeta) (see `barrier`), with xi_d = T(zeta_d):

    eps1  = xi - xi_d
    alpha = H^-1 (dot(xi_d) - K1 eps1)                       (virtual velocity)
    eps2  = dot(zeta) - alpha
    dot(eps1) = H dot(zeta) - dot(xi_d) = -K1 eps1 + H eps2

so V1 = eps1'eps1/2 has the cross term eps1' H eps2, which the acceleration command cancels with
`- H eps1` (erratum 4: the paper prints `- K1 eps1` there, and `ddot(alpha)` where the derivative
of the virtual control `dot(alpha)` is meant). With `cross_weight` c (default 1, the paper's) the
Lyapunov function is eps1'eps1/2 + c (eps2'eps2/2 + the adaptive terms) and the cancelling term
is -H eps1 / c: the same proof, a stiffness near a bound that a sampled loop can hold
(`barrier_margin`). The commanded acceleration is

    a_cmd = dot(alpha) + g + (1/m) A dot(zeta) - H eps1 / c - K2 eps2 - r(eta_hat, eps2) - d_hat

with r the robust term (per axis `eta_i eps_i / (|eps_i| + sigma)`, or the paper's norm form), and
the paper's bound-estimate adaptive law

    dot(eta_hat) = lambda eps2 o eps2 / (|eps2| + sigma)     (per axis, or with ||eps2||).

The thrust vector is F = m a_cmd (erratum 6: the paper's `U1 = m ||nu_p||` with a `nu_p` that
already contains m counts the mass twice; here m enters once, in F). `dot(alpha)` is computed
analytically from the state (no acceleration measurement):

    dot(alpha) = H^-1 (ddot(xi_d) - K1 dot(eps1)) - H^-2 dH/dt (dot(xi_d) - K1 eps1),
    ddot(xi_d) = H'(zeta_d) dot(zeta_d)^2 + H(zeta_d) ddot(zeta_d).

Moving bounds (a corridor, `offboard.control.corridor`; centered form only, see `barrier`): the
bounds l(t), u(t) have bounded first and second derivatives, and xi = T(zeta, l(t), u(t)) is, at
every instant, a bijection of (l(t), u(t)) onto R with H > 0. Its time derivative gains the bounds'
motion, dot(xi) = H dot(zeta) + P with P = (d xi/dl) dot(l) + (d xi/du) dot(u), and the reference
is transformed with the same walls, xi_d = T(zeta_d, l(t), u(t)), so dot(xi_d) = H_d dot(zeta_d) +
P_d. The virtual velocity takes P out:

    alpha = H^-1 (dot(xi_d) - P - K1 eps1)
    dot(eps1) = H dot(zeta) + P - dot(xi_d) = H (eps2 + alpha) + P - dot(xi_d) = -K1 eps1 + H eps2,

the fixed law's error dynamics exactly, so the acceleration command keeps its form and the same
V = eps1'eps1/2 + c (eps2'eps2/2 + the adaptive terms) gives the same dot(V) <= -eps1'K1 eps1 -
c eps2'K2 eps2 + c sigma sum eta_i (V holds no H, so H's time dependence adds nothing). Only
dot(alpha) changes; analytically, with dH/dt and dP/dt taken along the motion of x and the walls
(the bounds' second derivatives and the mixed partials enter here, `barrier`):

    dot(alpha)  = H^-1 (ddot(xi_d) - dP/dt - K1 dot(eps1)) - H^-2 dH/dt (dot(xi_d) - P - K1 eps1)
    ddot(xi_d)  = dH_d/dt dot(zeta_d) + H_d ddot(zeta_d) + dP_d/dt.

Why x stays inside: V is bounded by its initial value plus the residual set, so |eps1| is
bounded; a reference kept a distance delta > 0 inside the walls at every instant has a bounded
xi_d, so xi = xi_d + eps1 is bounded, and a bounded xi means x at least some delta' > 0 from
either moving wall (xi -> +-inf as x reaches one). That needs the walls never to meet (a half
width bounded below) and their derivatives bounded, so that dot(alpha) is: the corridors of
`corridor` have both by construction (a quintic narrowing to a positive width, a sinusoid, the
reference's analytic derivatives), and the config checks the reference's distance to the walls.
With the walls fixed P = dP/dt = 0 and every line above is the fixed law; an axis whose bounds do
not move takes the fixed law's own arithmetic, bit for bit.

Beyond the paper (d_hat, off unless configured): an adaptive estimate of the disturbance itself,
acceleration units, per axis. With d_tilde = Delta_p - d_hat and Delta_p constant,

    V = eps1'eps1/2 + eps2'eps2/2 + d_tilde'd_tilde/(2 gamma) + sum_i (eta_i - eta_hat_i)^2/(2 lambda)
    dot(eps2) = -H eps1 - K2 eps2 - r + Delta_p - d_hat
    dot(V) <= -eps1'K1 eps1 - eps2'K2 eps2 + eps2'd_tilde - d_tilde'dot(d_hat)/gamma + sigma sum eta_i

and the update `dot(d_hat) = gamma eps2` removes the indefinite cross term, leaving
dot(V) <= -eps1'K1 eps1 - eps2'K2 eps2 + sigma sum eta_i: uniform ultimate boundedness with a
residual set that shrinks with sigma, and exact cancellation of the constant part of Delta_p in
steady state (eps2 -> 0 requires d_hat -> Delta_p). The update is projected onto |d_hat_i| <= d_max
(the projection only removes terms that make dot(V) more negative) and frozen while the tilt or
thrust limit is active, because then the delivered acceleration is not a_cmd and integrating the
difference would wind the estimate up.

Hover thrust, learnt online (off unless configured): the autopilot's thrust per unit command is
what its hover thrust says, and a hover thrust that is off (ArduPilot SITL hovers at 0.369 where
MOT_THST_HOVER says 0.39) scales every delivered acceleration, horizontal ones included. With s the
true thrust effectiveness relative to the one assumed (s = assumed hover thrust / true hover
thrust) and s_hat its estimate, the command sent is a_cmd / s_hat and the vehicle gets
(s / s_hat) a_cmd, so dot(eps2) gains (s - s_hat)/s_hat a_cmd. With V + (s - s_hat)^2/(2 gamma_s),

    dot(V) gains (s - s_hat) (eps2'a_cmd / s_hat - dot(s_hat)/gamma_s)

and `dot(s_hat) = gamma_s eps2'a_cmd / s_hat` removes it: the same argument as for d_hat, for a
multiplicative error. Projected onto [thrust_scale_min, thrust_scale_max] and frozen while a
limit is active. In hover a_cmd ~ g e3, so s_hat and the vertical d_hat then explain the same
constant and would drift against each other: the config refuses both at once (see `config`).
The hover thrust it implies, assumed / s_hat, is what the runner records.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.barrier import AxisBarrier, PositionBounds
from offboard.control.linalg import ZERO3, Vec3
from offboard.control.types import ReferenceSample, RobustForm, TranslationalState


@dataclass(frozen=True, slots=True)
class NominalModel:
    """What the controller believes about the vehicle (not the truth)."""

    mass_kg: float = 2.0
    drag_kg_s: Vec3 = (0.0005, 0.0005, 0.0005)  # diag(A), N per m/s
    gravity_m_s2: float = 9.8


@dataclass(frozen=True, slots=True)
class BacksteppingParams:
    """Gains of the adaptive backstepping law (Methods 1 and 2).

    k1 (1/s): transformed-position gain; k2 (1/s): velocity-error gain.
    adapt_lambda (1/s per m/s): bound-estimate adaptation rate lambda_p; 0 turns adaptation off.
    adapt_sigma (m/s): the robust term's smoothing sigma_p.
    disturbance_gain (1/s^2): gamma of the disturbance estimate, 0 = off (the paper has none).
    disturbance_max_m_s2: projection bound |d_hat_i| <= this.
    thrust_gain (s^3/m^2): gamma_s of the thrust-effectiveness (hover thrust) estimate, 0 = off;
    thrust_scale_min / _max: its projection interval (dimensionless, 1 = as assumed).
    cross_weight: c >= 1 of the barrier's cross term -H eps1 / c (module docstring).
    """

    k1: Vec3 = (5.0, 5.0, 2.0)
    k2: Vec3 = (2.0, 2.0, 2.0)
    adapt_lambda: float = 0.001
    adapt_sigma: float = 0.001
    robust_form: RobustForm = RobustForm.PER_AXIS
    disturbance_gain: Vec3 = (0.0, 0.0, 0.0)
    disturbance_max_m_s2: float = 5.0
    thrust_gain: float = 0.0
    thrust_scale_min: float = 0.5
    thrust_scale_max: float = 2.0
    cross_weight: float = 1.0


@dataclass(frozen=True, slots=True)
class PDParams:
    """PD baseline (Method 3): a_cmd = a_d + g + kp e + kd de, e = desired - actual.

    kp (1/s^2), kd (1/s).
    """

    kp: Vec3 = (10.04, 10.04, 4.04)
    kd: Vec3 = (7.0, 7.0, 4.0)


@dataclass(frozen=True, slots=True)
class PositionAdaptiveState:
    """The outer loop's adaptive estimates, world ENU, m/s^2: bound estimate eta_hat (>= 0) and
    disturbance estimate d_hat; and the thrust effectiveness s_hat (1 = as assumed). Explicit
    values so they can be logged, reset and restored."""

    eta_hat_m_s2: Vec3 = ZERO3
    disturbance_hat_m_s2: Vec3 = ZERO3
    thrust_scale_hat: float = 1.0


@dataclass(frozen=True, slots=True)
class PositionLawOutput:
    """accel_cmd_enu_m_s2: the acceleration the thrust must produce (includes +g), ENU.
    eta_rate / disturbance_rate: time derivatives of the adaptive states (the caller integrates
    them, so that it can freeze them while a limit is active). eps1 (1/m), eps2 (m/s): errors."""

    accel_cmd_enu_m_s2: Vec3
    eta_rate: Vec3 = ZERO3
    disturbance_rate: Vec3 = ZERO3
    eps1: Vec3 = ZERO3
    eps2: Vec3 = ZERO3
    thrust_scale_rate: float = 0.0


def backstepping_law(
    state: TranslationalState,
    ref: ReferenceSample,
    bounds: PositionBounds,
    model: NominalModel,
    params: BacksteppingParams,
    adaptive: PositionAdaptiveState,
) -> PositionLawOutput:
    """Method 1 (and Method 2 with adapt_lambda = 0 and eta_hat = 0). Raises OutOfBoundsError
    when the state or the reference is at or beyond a bound."""
    axes = bounds.axes()
    eps1 = [0.0, 0.0, 0.0]
    eps2 = [0.0, 0.0, 0.0]
    base = [0.0, 0.0, 0.0]
    for i in range(3):
        b = axes[i]
        x, v = state.pos_enu_m[i], state.vel_enu_m_s[i]
        xd, vd, ad = ref.pos_enu_m[i], ref.vel_enu_m_s[i], ref.acc_enu_m_s2[i]
        if b.moving:
            e1, e2, h, dalpha = moving_axis_terms(b, x, v, xd, vd, ad, params.k1[i])
        else:
            h, hd = b.h(x), b.h(xd)
            dxi_d = hd * vd
            ddxi_d = b.dh_dx(xd) * vd * vd + hd * ad
            e1 = b.xi(x) - b.xi(xd)
            k1 = params.k1[i]
            num = dxi_d - k1 * e1
            alpha = num / h
            e2 = v - alpha
            de1 = h * v - dxi_d
            dalpha = (ddxi_d - k1 * de1) / h - b.dh_dt(x, v) * num / (h * h)
        g = model.gravity_m_s2 if i == 2 else 0.0
        base[i] = dalpha + g + model.drag_kg_s[i] * v / model.mass_kg - h * e1 / params.cross_weight - params.k2[i] * e2
        eps1[i], eps2[i] = e1, e2

    sigma = params.adapt_sigma
    if params.robust_form is RobustForm.NORM:
        denom = math.sqrt(eps2[0] ** 2 + eps2[1] ** 2 + eps2[2] ** 2) + sigma
        denoms = (denom, denom, denom)
    else:
        denoms = (abs(eps2[0]) + sigma, abs(eps2[1]) + sigma, abs(eps2[2]) + sigma)
    eta, dhat = adaptive.eta_hat_m_s2, adaptive.disturbance_hat_m_s2
    accel = tuple(base[i] - eta[i] * eps2[i] / denoms[i] - dhat[i] for i in range(3))
    eta_rate = tuple(params.adapt_lambda * eps2[i] * eps2[i] / denoms[i] for i in range(3))
    dist_rate = tuple(params.disturbance_gain[i] * eps2[i] for i in range(3))
    eps2_dot_accel = eps2[0] * accel[0] + eps2[1] * accel[1] + eps2[2] * accel[2]
    s_rate = params.thrust_gain * eps2_dot_accel / adaptive.thrust_scale_hat
    return PositionLawOutput(accel, eta_rate, dist_rate, tuple(eps1), tuple(eps2), s_rate)  # type: ignore[arg-type]


def moving_axis_terms(
    b: AxisBarrier, x: float, v: float, xd: float, vd: float, ad: float, k1: float
) -> tuple[float, float, float, float]:
    """(eps1, eps2, H, dot(alpha)) of one axis whose bounds move (module docstring: the virtual
    control without P, dot(alpha) with dP/dt and the walls' part of dH/dt)."""
    h, hd = b.h(x), b.h(xd)
    p, pd = b.partial_t(x), b.partial_t(xd)
    dxi_d = hd * vd + pd
    ddxi_d = b.h_rate(xd, vd) * vd + hd * ad + b.partial_t_rate(xd, vd)
    e1 = b.xi(x) - b.xi(xd)
    num = dxi_d - p - k1 * e1
    e2 = v - num / h
    de1 = h * v + p - dxi_d
    dalpha = (ddxi_d - b.partial_t_rate(x, v) - k1 * de1) / h - b.h_rate(x, v) * num / (h * h)
    return e1, e2, h, dalpha


def pd_law(state: TranslationalState, ref: ReferenceSample, model: NominalModel, params: PDParams) -> PositionLawOutput:
    """Method 3: PD on the position error with acceleration and gravity feed-forward, no barrier."""
    accel = []
    for i in range(3):
        e = ref.pos_enu_m[i] - state.pos_enu_m[i]
        de = ref.vel_enu_m_s[i] - state.vel_enu_m_s[i]
        g = model.gravity_m_s2 if i == 2 else 0.0
        accel.append(ref.acc_enu_m_s2[i] + g + params.kp[i] * e + params.kd[i] * de)
    return PositionLawOutput(tuple(accel))  # type: ignore[arg-type]


def integrate_adaptive(
    adaptive: PositionAdaptiveState,
    out: PositionLawOutput,
    dt_s: float,
    disturbance_max_m_s2: float,
    freeze_disturbance: bool,
    thrust_scale_range: tuple[float, float] = (0.5, 2.0),
) -> PositionAdaptiveState:
    """Explicit-Euler step of the adaptive laws; the disturbance estimate is projected onto
    |d_i| <= disturbance_max_m_s2, the thrust scale onto thrust_scale_range, and both are held
    while `freeze_disturbance` (a limit is active)."""
    eta = tuple(max(0.0, adaptive.eta_hat_m_s2[i] + dt_s * out.eta_rate[i]) for i in range(3))
    s_hat = adaptive.thrust_scale_hat
    if freeze_disturbance:
        dist = adaptive.disturbance_hat_m_s2
    else:
        if out.thrust_scale_rate != 0.0:
            s_hat = min(thrust_scale_range[1], max(thrust_scale_range[0], s_hat + dt_s * out.thrust_scale_rate))
        lim = disturbance_max_m_s2
        d, rate = adaptive.disturbance_hat_m_s2, out.disturbance_rate
        dist = (
            min(lim, max(-lim, d[0] + dt_s * rate[0])),
            min(lim, max(-lim, d[1] + dt_s * rate[1])),
            min(lim, max(-lim, d[2] + dt_s * rate[2])),
        )
    return PositionAdaptiveState(eta, dist, s_hat)  # type: ignore[arg-type]
