"""The plant: sim.dynamics.rk4_step_prepared, operation for operation, on the state array in
place (x: the flat 18-vector of sim.dynamics)."""

from __future__ import annotations

import math

from sim.kernel.jit import inline_kernel, kernel
from sim.kernel.layout import PLANT


@inline_kernel
def _stage(v, q, w, a, c):
    """sim.dynamics._stage_derivative: v (3), q (R row-major, 9), w (3) as tuples; a = the
    disturbances over m and J at the stage's time; c = (drag/m per axis, U1/m, g, gyroscopic)."""
    ax, ay, az, bx, by, bz = a
    cAx, cAy, cAz, T_m, g, cyz, czx, cxy = c
    vx, vy, vz = v
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = q
    wx, wy, wz = w
    dv = (ax - cAx * vx + r02 * T_m, ay - cAy * vy + r12 * T_m, az - cAz * vz + r22 * T_m - g)
    dq = (
        r01 * wz - r02 * wy,
        r02 * wx - r00 * wz,
        r00 * wy - r01 * wx,
        r11 * wz - r12 * wy,
        r12 * wx - r10 * wz,
        r10 * wy - r11 * wx,
        r21 * wz - r22 * wy,
        r22 * wx - r20 * wz,
        r20 * wy - r21 * wx,
    )
    dw = (cyz * wy * wz + bx, czx * wz * wx + by, cxy * wx * wy + bz)
    return dv, dq, dw


@inline_kernel
def _disturbances(p, s_f: float, s_t: float, ux: float, uy: float, uz: float):
    """(force disturbance / m, (torque + its disturbance) / J) per axis at one stage time."""
    k = PLANT
    m, Jx, Jy, Jz = p[k], p[k + 1], p[k + 2], p[k + 3]
    return (
        (p[k + 15] + p[k + 18] * s_f) / m,
        (p[k + 16] + p[k + 19] * s_f) / m,
        (p[k + 17] + p[k + 20] * s_f) / m,
        (ux + p[k + 24] * s_t) / Jx,
        (uy + p[k + 25] * s_t) / Jy,
        (uz + p[k + 26] * s_t) / Jz,
    )


@inline_kernel
def _ahead3(base, d, h: float):
    """base + h d for 3-tuples."""
    return (base[0] + h * d[0], base[1] + h * d[1], base[2] + h * d[2])


@inline_kernel
def _ahead9(base, d, h: float):
    """base + h d for 9-tuples."""
    return (
        base[0] + h * d[0],
        base[1] + h * d[1],
        base[2] + h * d[2],
        base[3] + h * d[3],
        base[4] + h * d[4],
        base[5] + h * d[5],
        base[6] + h * d[6],
        base[7] + h * d[7],
        base[8] + h * d[8],
    )


@kernel
def rk4_step(p, x, t_s: float, u, dt_s: float, renormalize: bool) -> None:
    """One RK4 step of x in place with u = (U1, tau x, y, z) held (sim.dynamics.rk4_step_prepared)."""
    k = PLANT
    h2 = 0.5 * dt_s
    h6 = dt_s / 6.0
    fw, fph, tw, tph = p[k + 11], p[k + 12], p[k + 13], p[k + 14]
    c = (p[k + 4], p[k + 5], p[k + 6], u[0] / p[k], p[k + 7], p[k + 8], p[k + 9], p[k + 10])
    sf0, sf1, sf2 = math.sin(fw * t_s + fph), math.sin(fw * (t_s + h2) + fph), math.sin(fw * (t_s + dt_s) + fph)
    if fw == tw and fph == tph:
        st0, st1, st2 = sf0, sf1, sf2
    else:
        st0, st1, st2 = math.sin(tw * t_s + tph), math.sin(tw * (t_s + h2) + tph), math.sin(tw * (t_s + dt_s) + tph)
    ux, uy, uz = u[1] + p[k + 21], u[2] + p[k + 22], u[3] + p[k + 23]
    a0 = _disturbances(p, sf0, st0, ux, uy, uz)
    a1 = _disturbances(p, sf1, st1, ux, uy, uz)
    a2 = _disturbances(p, sf2, st2, ux, uy, uz)
    v0 = (x[3], x[4], x[5])
    q0 = (x[6], x[7], x[8], x[9], x[10], x[11], x[12], x[13], x[14])
    w0 = (x[15], x[16], x[17])
    e0v, e0q, e0w = _stage(v0, q0, w0, a0, c)
    v1 = _ahead3(v0, e0v, h2)
    e1v, e1q, e1w = _stage(v1, _ahead9(q0, e0q, h2), _ahead3(w0, e0w, h2), a1, c)
    v2 = _ahead3(v0, e1v, h2)
    e2v, e2q, e2w = _stage(v2, _ahead9(q0, e1q, h2), _ahead3(w0, e1w, h2), a1, c)
    v3 = _ahead3(v0, e2v, dt_s)
    e3v, e3q, e3w = _stage(v3, _ahead9(q0, e2q, dt_s), _ahead3(w0, e2w, dt_s), a2, c)
    for i in range(3):
        x[i] = x[i] + h6 * (v0[i] + 2.0 * (v1[i] + v2[i]) + v3[i])
        x[3 + i] = v0[i] + h6 * (e0v[i] + 2.0 * (e1v[i] + e2v[i]) + e3v[i])
        x[15 + i] = w0[i] + h6 * (e0w[i] + 2.0 * (e1w[i] + e2w[i]) + e3w[i])
    for i in range(9):
        x[6 + i] = q0[i] + h6 * (e0q[i] + 2.0 * (e1q[i] + e2q[i]) + e3q[i])
    if renormalize:
        orthonormalize(x)


@inline_kernel
def orthonormalize(x) -> None:
    """offboard.control.linalg.orthonormalize of R = x[6:15] in place: R (3I - R^T R) / 2."""
    M = (x[6], x[7], x[8], x[9], x[10], x[11], x[12], x[13], x[14])
    E0 = M[0] * M[0] + M[3] * M[3] + M[6] * M[6]
    E1 = M[0] * M[1] + M[3] * M[4] + M[6] * M[7]
    E2 = M[0] * M[2] + M[3] * M[5] + M[6] * M[8]
    E3 = M[1] * M[0] + M[4] * M[3] + M[7] * M[6]
    E4 = M[1] * M[1] + M[4] * M[4] + M[7] * M[7]
    E5 = M[1] * M[2] + M[4] * M[5] + M[7] * M[8]
    E6 = M[2] * M[0] + M[5] * M[3] + M[8] * M[6]
    E7 = M[2] * M[1] + M[5] * M[4] + M[8] * M[7]
    E8 = M[2] * M[2] + M[5] * M[5] + M[8] * M[8]
    K = (
        1.5 - 0.5 * E0, -0.5 * E1, -0.5 * E2,
        -0.5 * E3, 1.5 - 0.5 * E4, -0.5 * E5,
        -0.5 * E6, -0.5 * E7, 1.5 - 0.5 * E8,
    )  # fmt: skip
    for i in range(3):
        a0, a1, a2 = M[3 * i], M[3 * i + 1], M[3 * i + 2]
        x[6 + 3 * i] = a0 * K[0] + a1 * K[3] + a2 * K[6]
        x[7 + 3 * i] = a0 * K[1] + a1 * K[4] + a2 * K[7]
        x[8 + 3 * i] = a0 * K[2] + a1 * K[5] + a2 * K[8]
