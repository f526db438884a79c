"""The airframe's inner loop: the paper's adaptive attitude law (offboard.control.attitude) or the
identified autopilot loop (sim.inner_loop_model), operation for operation.

cmd is the held command as an array: thrust (N), R_d (9), body rate (3), its derivative (3)."""

from __future__ import annotations

import math

from sim.kernel.jit import kernel
from sim.kernel.layout import (
    A_DCROSS,
    A_DGAIN,
    A_DMAX,
    A_FREEZE_SQ,
    A_LAMBDA,
    A_SIGMA,
    ATT_ROBUST_NORM,
    ATT_SQRT,
    AXES,
    AXIS_SIZE,
    IL_ACCEL_PER_NORM,
    IL_G,
    IL_HOVER,
    IL_MASS,
    IL_MAX_THRUST,
    J_NOM,
    K3,
    K4,
    THR_A,
    THR_DELAY_N,
    THR_TAU,
)
from sim.kernel.linalg import euler_zyx, mat_T_mul, matrix_from_euler_zyx, swap_frames
from sim.kernel.pymath import py_max, py_min, wrap_pi

CMD_SIZE = 16
_TRACE_FLOOR = 1e-6


@kernel
def _desired_rates(Re, cmd):
    """R^T R_d w_d and its derivative's counterpart (Re^T applied), or zeros when none is set."""
    a0, a1, a2, b0, b1, b2 = cmd[10], cmd[11], cmd[12], cmd[13], cmd[14], cmd[15]
    if a0 or a1 or a2 or b0 or b1 or b2:
        wd = (
            Re[0] * a0 + Re[3] * a1 + Re[6] * a2,
            Re[1] * a0 + Re[4] * a1 + Re[7] * a2,
            Re[2] * a0 + Re[5] * a1 + Re[8] * a2,
        )
        wdd = (
            Re[0] * b0 + Re[3] * b1 + Re[6] * b2,
            Re[1] * b0 + Re[4] * b1 + Re[7] * b2,
            Re[2] * b0 + Re[5] * b1 + Re[8] * b2,
        )
        return wd, wdd
    return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)


@kernel
def attitude_law(p, x, cmd, att, dt_s: float):
    """offboard.control.attitude.attitude_law: the torque (N m, FLU); att (eta_hat 3, torque_hat 3)
    is advanced in place."""
    R = (x[6], x[7], x[8], x[9], x[10], x[11], x[12], x[13], x[14])
    Rd = (cmd[1], cmd[2], cmd[3], cmd[4], cmd[5], cmd[6], cmd[7], cmd[8], cmd[9])
    Re = mat_T_mul(Rd, R)
    s = 1.0 + Re[0] + Re[4] + Re[8]
    if not s > _TRACE_FLOOR:
        s = _TRACE_FLOOR
    c = 0.5 / math.sqrt(s) if p[ATT_SQRT] else 1.0 / (2.0 * s)
    eR = (c * (Re[7] - Re[5]), c * (Re[2] - Re[6]), c * (Re[3] - Re[1]))
    wx, wy, wz = x[15], x[16], x[17]
    wd, wdd = _desired_rates(Re, cmd)
    ew = (wx - wd[0], wy - wd[1], wz - wd[2])
    Jx, Jy, Jz = p[J_NOM], p[J_NOM + 1], p[J_NOM + 2]
    g = ((Jz - Jy) * wy * wz, (Jx - Jz) * wz * wx, (Jy - Jx) * wx * wy)
    cc = (wy * wd[2] - wz * wd[1], wz * wd[0] - wx * wd[2], wx * wd[1] - wy * wd[0])
    sigma = p[A_SIGMA]
    if p[ATT_ROBUST_NORM]:
        dn = math.sqrt(ew[0] * ew[0] + ew[1] * ew[1] + ew[2] * ew[2]) + sigma
        d = (dn, dn, dn)
    else:
        d = (abs(ew[0]) + sigma, abs(ew[1]) + sigma, abs(ew[2]) + sigma)
    torque = (
        -p[K3] * eR[0] - p[K4] * ew[0] - att[0] * ew[0] / d[0] - att[3] + g[0] + Jx * (wdd[0] - cc[0]),
        -p[K3 + 1] * eR[1] - p[K4 + 1] * ew[1] - att[1] * ew[1] / d[1] - att[4] + g[1] + Jy * (wdd[1] - cc[1]),
        -p[K3 + 2] * eR[2] - p[K4 + 2] * ew[2] - att[2] * ew[2] / d[2] - att[5] + g[2] + Jz * (wdd[2] - cc[2]),
    )
    lam = p[A_LAMBDA] * dt_s
    if lam:
        for i in range(3):
            att[i] = att[i] + lam * ew[i] * ew[i] / d[i]
    gx, gy, gz = p[A_DGAIN], p[A_DGAIN + 1], p[A_DGAIN + 2]
    if (gx or gy or gz) and eR[0] * eR[0] + eR[1] * eR[1] + eR[2] * eR[2] <= p[A_FREEZE_SQ]:
        k, lim = p[A_DCROSS], p[A_DMAX]
        for i in range(3):
            att[3 + i] = py_min(lim, py_max(-lim, att[3 + i] + dt_s * p[A_DGAIN + i] * (ew[i] + k * eR[i])))
    return torque


@kernel
def channel_step(p, ms, line, j: int, u: float, rate_ff: float, dt: float) -> float:
    """sim.inner_loop_model._Channel.step of channel j (0 roll, 1 pitch, 2 yaw, 3 thrust): ms[j] =
    (y, ydot, head of the delay line), line[j] = the delay line of (command, feed-forward)."""
    if j < 3:
        b = AXES + j * AXIS_SIZE
        second, n, tau, a, wn, zeta, gain = p[b], int(p[b + 1]), p[b + 2], p[b + 3], p[b + 4], p[b + 5], p[b + 6]
    else:
        second, n, tau, a, wn, zeta, gain = 0.0, int(p[THR_DELAY_N]), p[THR_TAU], p[THR_A], 0.0, 0.0, 1.0
    if n > 0:
        h = int(ms[j, 2])
        delayed, ff = line[j, h, 0], line[j, h, 1]
        line[j, h, 0], line[j, h, 1] = u, rate_ff
        ms[j, 2] = (h + 1) % n
    else:
        delayed, ff = u, rate_ff
    target, ff = gain * delayed, gain * ff
    y, ydot = ms[j, 0], ms[j, 1]
    if second:
        ydot += dt * (wn * wn * (target - y) + 2.0 * zeta * wn * (ff - ydot))
        y += dt * ydot
    else:
        settle = target + tau * ff
        y_next = settle + (y - settle) * a
        ydot = (y_next - y) / dt
        y = y_next
    ms[j, 0], ms[j, 1] = y, ydot
    return y


@kernel
def _euler_rates(roll: float, pitch: float, p_: float, q: float, r: float):
    """sim.inner_loop_model._euler_rates of body rates (FRD)."""
    if not (p_ or q or r):
        return 0.0, 0.0, 0.0
    sr, cr = math.sin(roll), math.cos(roll)
    cp, tp = math.cos(pitch), math.tan(pitch)
    return p_ + (sr * q + cr * r) * tp, cr * q - sr * r, (sr * q + cr * r) / cp


@kernel
def identified_step(p, ms, line, cmd, dt: float, x) -> float:
    """sim.inner_loop_model.InnerLoopModel.step: sets x's attitude and body rates; returns the
    collective thrust (N). ms[4, 0] is the unwrapped yaw command."""
    Rd = (cmd[1], cmd[2], cmd[3], cmd[4], cmd[5], cmd[6], cmd[7], cmd[8], cmd[9])
    roll_c, pitch_c, yaw_c = euler_zyx(swap_frames(Rd))
    ms[4, 0] = ms[4, 0] + wrap_pi(yaw_c - ms[4, 0])
    dr, dp, dy = _euler_rates(roll_c, pitch_c, cmd[10], -cmd[11], -cmd[12])
    roll = channel_step(p, ms, line, 0, roll_c, dr, dt)
    pitch = channel_step(p, ms, line, 1, pitch_c, dp, dt)
    yaw = channel_step(p, ms, line, 2, ms[4, 0], dy, dt)
    R = swap_frames(matrix_from_euler_zyx(roll, pitch, yaw))
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    droll, dpitch, dyaw = ms[0, 1], ms[1, 1], ms[2, 1]
    rate_frd = (droll - sp * dyaw, cr * dpitch + sr * cp * dyaw, -sr * dpitch + cr * cp * dyaw)
    t_norm = channel_step(p, ms, line, 3, cmd[0] / p[IL_MAX_THRUST], 0.0, dt)
    thrust_n = py_max(0.0, p[IL_MASS] * (p[IL_ACCEL_PER_NORM] * (t_norm - p[IL_HOVER]) + p[IL_G]))
    for i in range(9):
        x[6 + i] = R[i]
    x[15], x[16], x[17] = rate_frd[0], -rate_frd[1], -rate_frd[2]
    return thrust_n
