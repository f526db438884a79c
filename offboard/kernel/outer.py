"""The outer loop (offboard.control.outer_loop.outer_step with position.py, barrier.py and
thrust_attitude.py), operation for operation, fixed or moving bounds (a corridor's walls at this
instant: their rates and accelerations in p). ref is a reference sample as a flat 12-sequence
(position 3, velocity 3, acceleration 3, yaw, yaw rate, yaw acceleration); ad is the adaptive
state array (eta_hat 3, d_hat 3, s_hat), advanced in place; the command goes to cmd (CMD_SIZE:
thrust, R_d 9, body rate 3, its derivative 3). work (WORK_SIZE) holds what the diagnostics read
(WORK_* below). Failures come back as layout.END_* codes with their details, as
sim.closed_loop and the runner word them."""

from __future__ import annotations

import math

from offboard.kernel.jit import kernel
from offboard.kernel.layout import (
    BARRIER_PAPER,
    CENTER,
    CROSS_W,
    DGAIN,
    DMAX,
    END_NON_FINITE_COMMAND,
    END_NONE,
    END_NORMALIZE,
    END_OUT_OF_BOUNDS,
    END_OVERFLOW,
    HALF_W,
    K1,
    K2,
    KD,
    KP,
    LAMBDA,
    LO,
    LO_ACC,
    LO_RATE,
    METHOD,
    METHOD_ADAPTIVE,
    METHOD_NON_ADAPTIVE,
    METHOD_PD,
    MODEL_DRAG,
    MODEL_G,
    MODEL_MASS,
    ROBUST_NORM,
    SIGMA,
    TAN_TILT,
    TGAIN,
    THRUST_MAX,
    THRUST_MAX_SQ,
    THRUST_MIN,
    TS_MAX,
    TS_MIN,
    TWO,
    UP,
    UP_ACC,
    UP_RATE,
)
from offboard.kernel.pymath import hypot, py_max, py_min

CMD_SIZE = 16
# work: accel (3), eta rate (3), disturbance rate (3), eps2 (3), thrust-scale rate, eps1 (3), the
# per-axis base (3), the limited thrust vector (3, N ENU), tilt limited, thrust limited
WORK_ACCEL, WORK_ETA_RATE, WORK_D_RATE, WORK_EPS2, WORK_S_RATE, WORK_EPS1 = 0, 3, 6, 9, 12, 13
WORK_LIMITED, WORK_TILT, WORK_THRUST_LIMITED = 19, 22, 23
WORK_SIZE = 24


@kernel
def _barrier(p, i: int, x: float):
    """(xi, H, dH/dx) of axis i at x (offboard.control.barrier.AxisBarrier), x inside."""
    lo, up = p[LO + i], p[UP + i]
    d = (x - lo) * (up - x)
    xi = (x - p[CENTER + i]) / ((x - lo) * (up - x))
    if p[BARRIER_PAPER]:
        n = x * x - lo * up
        dd = up + lo - 2.0 * x
        return xi, n / (d * d), (2.0 * x * d - 2.0 * n * dd) / (d * d * d)
    w = p[HALF_W + i]
    u = x - p[CENTER + i]
    return xi, (w * w + u * u) / (d * d), 2.0 * u * (3.0 * w * w + u * u) / (d * d * d)


@kernel
def _outside(p, i: int, x: float) -> bool:
    return not (p[LO + i] < x < p[UP + i])


@kernel
def _moving(p, i: int) -> bool:
    """AxisBarrier.moving: any rate or acceleration of the walls non-zero."""
    return p[LO_RATE + i] != 0.0 or p[UP_RATE + i] != 0.0 or p[LO_ACC + i] != 0.0 or p[UP_ACC + i] != 0.0


@kernel
def _partial_t(p, i: int, x: float) -> float:
    """AxisBarrier.partial_t."""
    dl, du = x - p[LO + i], p[UP + i] - x
    return -0.5 * (p[LO_RATE + i] / (dl * dl) + p[UP_RATE + i] / (du * du))


@kernel
def _h_rate(p, i: int, x: float, v: float) -> float:
    """AxisBarrier.h_rate."""
    dl, du = x - p[LO + i], p[UP + i] - x
    return (v - p[UP_RATE + i]) / (du * du * du) - (v - p[LO_RATE + i]) / (dl * dl * dl)


@kernel
def _partial_t_rate(p, i: int, x: float, v: float) -> float:
    """AxisBarrier.partial_t_rate."""
    dl, du = x - p[LO + i], p[UP + i] - x
    lr, ur = p[LO_RATE + i], p[UP_RATE + i]
    return (
        (v - lr) * lr / (dl * dl * dl)
        - 0.5 * p[LO_ACC + i] / (dl * dl)
        + (ur - v) * ur / (du * du * du)
        - 0.5 * p[UP_ACC + i] / (du * du)
    )


@kernel
def _moving_axis_terms(p, i: int, x: float, v: float, xd: float, vd: float, ad: float, k1: float):
    """offboard.control.position.moving_axis_terms: (eps1, eps2, H, dot(alpha))."""
    xi, h, _ = _barrier(p, i, x)
    xi_d, hd, _ = _barrier(p, i, xd)
    pt, ptd = _partial_t(p, i, x), _partial_t(p, i, xd)
    dxi_d = hd * vd + ptd
    ddxi_d = _h_rate(p, i, xd, vd) * vd + hd * ad + _partial_t_rate(p, i, xd, vd)
    e1 = xi - xi_d
    num = dxi_d - pt - k1 * e1
    e2 = v - num / h
    de1 = h * v + pt - dxi_d
    dalpha = (ddxi_d - _partial_t_rate(p, i, x, v) - k1 * de1) / h - _h_rate(p, i, x, v) * num / (h * h)
    return e1, e2, h, dalpha


@kernel
def _backstepping_base(p, pos, vel, ref, eps1, eps2, base) -> tuple[int, int, float]:
    """The per-axis part of backstepping_law into eps1, eps2, base; (END_OUT_OF_BOUNDS, axis,
    value) for a state or reference at or beyond a bound, checked in the reference's order."""
    for i in range(3):
        x, v = pos[i], vel[i]
        xd, vd, a_d = ref[i], ref[3 + i], ref[6 + i]
        if _outside(p, i, x):
            return END_OUT_OF_BOUNDS, i, x
        if _outside(p, i, xd):
            return END_OUT_OF_BOUNDS, i, xd
        k1 = p[K1 + i]
        if _moving(p, i):
            e1, e2, h, dalpha = _moving_axis_terms(p, i, x, v, xd, vd, a_d, k1)
        else:
            xi, h, dh = _barrier(p, i, x)
            xi_d, hd, dhd = _barrier(p, i, xd)
            dxi_d = hd * vd
            ddxi_d = dhd * vd * vd + hd * a_d
            e1 = xi - xi_d
            num = dxi_d - k1 * e1
            alpha = num / h
            e2 = v - alpha
            de1 = h * v - dxi_d
            dalpha = (ddxi_d - k1 * de1) / h - dh * v * num / (h * h)
        g = p[MODEL_G] if i == 2 else 0.0
        base[i] = dalpha + g + p[MODEL_DRAG + i] * v / p[MODEL_MASS] - h * e1 / p[CROSS_W] - p[K2 + i] * e2
        eps1[i], eps2[i] = e1, e2
    return END_NONE, 0, 0.0


@kernel
def square(p, v: float) -> tuple[float, bool]:
    """CPython's v ** 2 (libm pow) and whether it raised OverflowError (finite v, inf result)."""
    r = math.pow(v, p[TWO])
    return r, math.isinf(r) and not math.isinf(v)


@kernel
def backstepping_law(p, pos, vel, ref, ad, work) -> tuple[int, int, float]:
    """offboard.control.position.backstepping_law: work[0:3] accel, [3:6] eta rate, [6:9]
    disturbance rate, [9:12] eps2, [12] thrust-scale rate. Method 2 flies it with zero estimates."""
    eps1, eps2, base = work[13:16], work[9:12], work[16:19]
    code, axis, value = _backstepping_base(p, pos, vel, ref, eps1, eps2, base)
    if code != END_NONE:
        return code, axis, value
    sigma = p[SIGMA]
    if p[ROBUST_NORM]:
        q0, o0 = square(p, eps2[0])
        q1, o1 = square(p, eps2[1])
        q2, o2 = square(p, eps2[2])
        if o0 or o1 or o2:
            return END_OVERFLOW, 0, 0.0
        dn = math.sqrt(q0 + q1 + q2) + sigma
        den = (dn, dn, dn)
    else:
        den = (abs(eps2[0]) + sigma, abs(eps2[1]) + sigma, abs(eps2[2]) + sigma)
    adaptive = p[METHOD] == METHOD_ADAPTIVE
    for i in range(3):
        eta, dhat = (ad[i], ad[3 + i]) if adaptive else (0.0, 0.0)
        work[i] = base[i] - eta * eps2[i] / den[i] - dhat
        work[3 + i] = p[LAMBDA] * eps2[i] * eps2[i] / den[i]
        work[6 + i] = p[DGAIN + i] * eps2[i]
    e_dot_a = eps2[0] * work[0] + eps2[1] * work[1] + eps2[2] * work[2]
    work[12] = p[TGAIN] * e_dot_a / (ad[6] if adaptive else 1.0)
    return END_NONE, 0, 0.0


@kernel
def pd_law(p, pos, vel, ref, work) -> None:
    """offboard.control.position.pd_law into work[0:3]."""
    for i in range(3):
        e = ref[i] - pos[i]
        de = ref[3 + i] - vel[i]
        g = p[MODEL_G] if i == 2 else 0.0
        work[i] = ref[6 + i] + g + p[KP + i] * e + p[KD + i] * de


@kernel
def limit_thrust_vector(p, fx: float, fy: float, fz: float):
    """offboard.control.thrust_attitude.limit_thrust_vector: (fx, fy, fz, tilt, thrust limited)."""
    thrust_limited = False
    if fz < p[THRUST_MIN]:
        fz = p[THRUST_MIN]
        thrust_limited = True
    horizontal = hypot(fx, fy)
    max_horizontal = fz * p[TAN_TILT]
    tilt_limited = horizontal > max_horizontal
    if tilt_limited:
        k = max_horizontal / horizontal
        fx, fy, horizontal = fx * k, fy * k, max_horizontal
    if fz * fz + horizontal * horizontal > p[THRUST_MAX_SQ]:
        thrust_limited = True
        if fz >= p[THRUST_MAX]:
            fx, fy, fz = 0.0, 0.0, p[THRUST_MAX]
        else:
            k = math.sqrt(p[THRUST_MAX_SQ] - fz * fz) / horizontal
            fx, fy = fx * k, fy * k
    return fx, fy, fz, tilt_limited, thrust_limited


@kernel
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def rotation_from_thrust_and_yaw(b3, yaw: float):
    """offboard.control.thrust_attitude.rotation_from_thrust_and_yaw: (normalised, R_d as a
    row-major 9-tuple); normalised False where the reference raises ValueError."""
    b2c = (-math.sin(yaw), math.cos(yaw), 0.0)
    c = _cross(b2c, b3)
    n = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    if not n > 0.0:
        return False, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    b1 = (c[0] / n, c[1] / n, c[2] / n)
    b2 = _cross(b3, b1)
    return True, (b1[0], b2[0], b3[0], b1[1], b2[1], b3[1], b1[2], b2[2], b3[2])


@kernel
def attitude_thrust_from_force(p, force, yaw: float, yaw_rate: float, yaw_acc: float, cmd, limited):
    """offboard.control.thrust_attitude.attitude_thrust_from_force into cmd, the limited thrust
    vector into limited (3); returns (normalised, tilt limited, thrust limited): normalised False
    where the reference raises ValueError."""
    fx, fy, fz, tilt, thr = limit_thrust_vector(p, force[0], force[1], force[2])
    limited[0], limited[1], limited[2] = fx, fy, fz
    thrust_n = math.sqrt(fx * fx + fy * fy + fz * fz)
    ok, R = rotation_from_thrust_and_yaw((fx / thrust_n, fy / thrust_n, fz / thrust_n), yaw)
    if not ok:
        return False, tilt, thr
    cmd[0] = thrust_n
    for i in range(9):
        cmd[1 + i] = R[i]
    for i in range(3):
        cmd[10 + i] = R[i] * 0.0 + R[3 + i] * 0.0 + R[6 + i] * yaw_rate
        cmd[13 + i] = R[i] * 0.0 + R[3 + i] * 0.0 + R[6 + i] * yaw_acc
    return True, tilt, thr


@kernel
def _all_finite(a) -> bool:
    for v in a:  # noqa: SIM110 (numba has no all() over a generator)
        if not math.isfinite(v):
            return False
    return True


@kernel
def integrate_adaptive(p, ad, work, dt: float, freeze: bool) -> None:
    """offboard.control.position.integrate_adaptive (Method 1) in place."""
    for i in range(3):
        ad[i] = py_max(0.0, ad[i] + dt * work[3 + i])
    if freeze:
        return
    if work[12] != 0.0:
        ad[6] = py_min(p[TS_MAX], py_max(p[TS_MIN], ad[6] + dt * work[12]))
    lim = p[DMAX]
    for i in range(3):
        ad[3 + i] = py_min(lim, py_max(-lim, ad[3 + i] + dt * work[6 + i]))


@kernel
def position_law(p, pos, vel, ref, ad, work) -> tuple[int, int, float]:
    """offboard.control.outer_loop.position_law into work (backstepping_law's slots; PD's errors
    and rates are zero); (END_OUT_OF_BOUNDS, axis, value) for a state or reference outside."""
    if p[METHOD] == METHOD_PD:
        pd_law(p, pos, vel, ref, work)
        for i in range(3, 19):
            work[i] = 0.0
        return END_NONE, 0, 0.0
    return backstepping_law(p, pos, vel, ref, ad, work)


@kernel
def command_from_accel(p, a0: float, a1: float, a2: float, ref, scale: float, cmd, work, detail) -> int:
    """offboard.control.outer_loop.command_from_accel into cmd (the limited thrust vector and the
    limit flags into work): END_NONE, END_NORMALIZE (the reference's ValueError) or
    END_NON_FINITE_COMMAND (detail: the force)."""
    m = p[MODEL_MASS] / scale
    force = (m * a0, m * a1, m * a2)
    ok, tilt, thr = attitude_thrust_from_force(
        p, force, ref[9], ref[10], ref[11], cmd, work[WORK_LIMITED : WORK_LIMITED + 3]
    )
    work[WORK_TILT], work[WORK_THRUST_LIMITED] = tilt, thr
    if not ok:
        return END_NORMALIZE
    if not (_all_finite(force) and math.isfinite(cmd[0]) and _all_finite(cmd[1:10])):
        detail[0], detail[1], detail[2] = force
        return END_NON_FINITE_COMMAND
    return END_NONE


@kernel
def advance_adaptive(p, ad, work, dt: float) -> None:
    """offboard.control.outer_loop.advance_adaptive in place (after command_from_accel)."""
    method = p[METHOD]
    if method == METHOD_ADAPTIVE:
        integrate_adaptive(p, ad, work, dt, work[WORK_TILT] != 0.0 or work[WORK_THRUST_LIMITED] != 0.0)
    elif method == METHOD_NON_ADAPTIVE:
        for i in range(7):
            ad[i] = 1.0 if i == 6 else 0.0


@kernel
def thrust_scale(p, ad) -> float:
    """The learnt thrust effectiveness the command divides by (Method 1 only)."""
    return ad[6] if p[METHOD] == METHOD_ADAPTIVE else 1.0


@kernel
def outer_step(p, pos, vel, ref, ad, cmd, work, dt: float, detail) -> tuple[int, bool]:
    """One outer step: (END_* code, tilt limited); cmd and ad updated when the code is END_NONE
    (and the limited thrust vector in work[19:22], N ENU, as the latency-aware law records it);
    detail holds the axis and value (out of bounds) or the force (non-finite command)."""
    code, axis, value = position_law(p, pos, vel, ref, ad, work)
    if code != END_NONE:
        detail[0], detail[1] = axis, value
        return code, False
    code = command_from_accel(p, work[0], work[1], work[2], ref, thrust_scale(p, ad), cmd, work, detail)
    if code != END_NONE:
        return code, False
    advance_adaptive(p, ad, work, dt)
    return END_NONE, work[WORK_TILT] != 0.0
