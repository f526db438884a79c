"""The paper's rigid-body quadrotor plant, as a right-hand side f(t, x, u, params) and an RK4 step.

    dot(p) = v
    dot(v) = -(1/m) A v - g + (1/m) R e3 U1 + (1/m) d_F(t)
    dot(R) = R w^x
    J dot(w) = -w x J w + tau + d_tau(t)

World ENU (z up), body FLU, g = [0, 0, 9.8] entering as -g. The paper's force disturbance is given
in N (0.16 + 0.08 sin t per axis), so it enters divided by the true mass; its torque disturbance in
N m (0.001 + 0.0005 sin t per axis). The parameters' type, `PlantParams`, is the config's
(`offboard.config.plant_params`).

The state inside the integrator is a flat 18-tuple for speed: (px, py, pz, vx, vy, vz, R00..R22
row-major, wx, wy, wz); `pack`/`unpack` convert to and from `PlantState` (the named form the code
around the integrator reads), and the slices and indices below name its parts. After each RK4 step
R is re-orthonormalised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.config.plant_params import PlantParams
from offboard.control.linalg import IDENTITY3, ZERO3, Mat3, Vec3, orthonormalize

State = tuple  # flat 18-tuple, see module docstring

# where each quantity sits in the flat state
POS_ENU_M = slice(0, 3)
VEL_ENU_M_S = slice(3, 6)
R_ENU_FROM_FLU = slice(6, 15)  # row-major
RATE_FLU_RAD_S = slice(15, 18)
Z_ENU_M = 2  # height
VZ_ENU_M_S = 5  # climb rate
R22 = 14  # body z projected on world up: the cosine of the tilt


@dataclass(frozen=True, slots=True)
class PlantState:
    pos_enu_m: Vec3 = ZERO3
    vel_enu_m_s: Vec3 = ZERO3
    R_enu_from_flu: Mat3 = IDENTITY3
    rate_flu_rad_s: Vec3 = ZERO3


def pack(s: PlantState) -> State:
    return (*s.pos_enu_m, *s.vel_enu_m_s, *s.R_enu_from_flu, *s.rate_flu_rad_s)


def unpack(x: State) -> PlantState:
    return PlantState(
        tuple(x[POS_ENU_M]),
        tuple(x[VEL_ENU_M_S]),
        tuple(x[R_ENU_FROM_FLU]),
        tuple(x[RATE_FLU_RAD_S]),
    )


def f(t_s: float, x: State, u: tuple[float, float, float, float], p: PlantParams) -> list[float]:
    """dx/dt of the plant at time t_s for input u = (U1 [N], tau_x, tau_y, tau_z [N m, FLU])."""
    return _f(x, u, p, p.force_disturbance_n.at(t_s), p.torque_disturbance_n_m.at(t_s))


def _f(x, u, p: PlantParams, fd: Vec3, td: Vec3) -> list:
    """dx/dt with the disturbances already evaluated (the RK4 stages share them)."""
    vx, vy, vz = x[3], x[4], x[5]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = x[6:15]
    wx, wy, wz = x[15], x[16], x[17]
    m = p.mass_kg
    A = p.drag_kg_s
    thrust_over_m = u[0] / m
    ax = (-A[0] * vx + fd[0]) / m + r02 * thrust_over_m
    ay = (-A[1] * vy + fd[1]) / m + r12 * thrust_over_m
    az = (-A[2] * vz + fd[2]) / m + r22 * thrust_over_m - p.gravity_m_s2
    Jx, Jy, Jz = p.inertia_kg_m2
    # dot(R) = R hat(w), hat(w) = [[0,-wz,wy],[wz,0,-wx],[-wy,wx,0]]; J dot(w) = -w x Jw + tau + d
    # fmt: off
    return [
        vx, vy, vz, ax, ay, az,
        r01 * wz - r02 * wy, r02 * wx - r00 * wz, r00 * wy - r01 * wx,
        r11 * wz - r12 * wy, r12 * wx - r10 * wz, r10 * wy - r11 * wx,
        r21 * wz - r22 * wy, r22 * wx - r20 * wz, r20 * wy - r21 * wx,
        ((Jy - Jz) * wy * wz + u[1] + td[0]) / Jx,
        ((Jz - Jx) * wz * wx + u[2] + td[1]) / Jy,
        ((Jx - Jy) * wx * wy + u[3] + td[2]) / Jz,
    ]
    # fmt: on


def _stage_derivative(vx, vy, vz, r00, r01, r02, r10, r11, r12, r20, r21, r22, wx, wy, wz, a, c) -> tuple:  # noqa: PLR0913
    """d/dt of (v, R row-major, w) at one RK4 stage: the arithmetic of `_f` term for term.
    a = (force disturbance / m per axis, (tau + torque disturbance) / J per axis) at the stage's
    time; c = (drag / m per axis, U1 / m, g, the three (J_j - J_k) / J_i). Positions take no
    derivative here (dp/dt is the stage's v)."""
    ax, ay, az, bx, by, bz = a
    cAx, cAy, cAz, T_m, g, cyz, czx, cxy = c
    return (
        ax - cAx * vx + r02 * T_m,
        ay - cAy * vy + r12 * T_m,
        az - cAz * vz + r22 * T_m - g,
        r01 * wz - r02 * wy,
        r02 * wx - r00 * wz,
        r00 * wy - r01 * wx,
        r11 * wz - r12 * wy,
        r12 * wx - r10 * wz,
        r10 * wy - r11 * wx,
        r21 * wz - r22 * wy,
        r22 * wx - r20 * wz,
        r20 * wy - r21 * wx,
        cyz * wy * wz + bx,
        czx * wz * wx + by,
        cxy * wx * wy + bz,
    )


def plant_constants(p: PlantParams) -> tuple:
    """What `rk4_step_prepared` needs of the plant, computed once: mass, inertia, drag / m, g,
    the (J_j - J_k) / J_i of the gyroscopic terms, and the disturbances' omega, phase, bias and
    amplitude (force, then torque)."""
    m = p.mass_kg
    Jx, Jy, Jz = p.inertia_kg_m2
    fd, td = p.force_disturbance_n, p.torque_disturbance_n_m
    return (
        m, Jx, Jy, Jz, p.drag_kg_s[0] / m, p.drag_kg_s[1] / m, p.drag_kg_s[2] / m, p.gravity_m_s2,
        (Jy - Jz) / Jx, (Jz - Jx) / Jy, (Jx - Jy) / Jz,
        fd.omega_rad_s, fd.phase_rad, td.omega_rad_s, td.phase_rad, *fd.bias, *fd.amplitude, *td.bias, *td.amplitude,
    )  # fmt: skip


def rk4_step(t_s: float, x: State, u, dt_s: float, p: PlantParams, renormalize: bool = True) -> State:
    """One classical Runge-Kutta step of length dt_s with u held, R re-orthonormalised after
    (unless `renormalize` is False: RK4 drifts off SO(3) by ~1e-13 a step, so a caller stepping
    at 1 kHz may renormalise every few steps and save a tenth of the cost). See
    `rk4_step_prepared`, which a caller stepping one plant many times calls directly."""
    return rk4_step_prepared(t_s, x, u, dt_s, plant_constants(p), renormalize)


def rk4_step_prepared(t_s: float, x: State, u, dt_s: float, k: tuple, renormalize: bool = True) -> State:
    """`rk4_step` with the plant's constants k = plant_constants(p) computed by the caller.

    Why it is written this way: it is the hot path (50 000 calls per simulated 50 s), so it does
    the arithmetic of `rk4_reference` (RK4 over `f`) in the same order but on local floats: the
    constants of the plant once (`plant_constants`; the airframe keeps them), the disturbances
    once per distinct stage time, each stage's derivative one `_stage_derivative`
    call with the stage state as 15 floats, no lists. About twice as fast as the reference in
    CPython; `tests/test_dynamics.py` checks that the two agree. v0x.., q00.., w0x..: the state
    at the start; vNx: stage N's velocity; eN*: stage N's derivatives.
    """
    h2 = 0.5 * dt_s
    h6 = dt_s / 6.0
    # fmt: off
    (m, Jx, Jy, Jz, cAx, cAy, cAz, g, cyz, czx, cxy, fw, fph, tw, tph,
     fbx, fby, fbz, fax, fay, faz, tbx, tby, tbz, tax, tay, taz) = k
    c = (cAx, cAy, cAz, u[0] / m, g, cyz, czx, cxy)
    # disturbances at t, t + dt/2, t + dt: bias + amplitude sin(omega t + phase), one sine per time
    # when force and torque share omega and phase
    sf0, sf1, sf2 = math.sin(fw * t_s + fph), math.sin(fw * (t_s + h2) + fph), math.sin(fw * (t_s + dt_s) + fph)
    if fw == tw and fph == tph:
        st0, st1, st2 = sf0, sf1, sf2
    else:
        st0, st1, st2 = math.sin(tw * t_s + tph), math.sin(tw * (t_s + h2) + tph), math.sin(tw * (t_s + dt_s) + tph)
    ux, uy, uz = u[1] + tbx, u[2] + tby, u[3] + tbz
    a0 = ((fbx + fax * sf0) / m, (fby + fay * sf0) / m, (fbz + faz * sf0) / m,
          (ux + tax * st0) / Jx, (uy + tay * st0) / Jy, (uz + taz * st0) / Jz)
    a1 = ((fbx + fax * sf1) / m, (fby + fay * sf1) / m, (fbz + faz * sf1) / m,
          (ux + tax * st1) / Jx, (uy + tay * st1) / Jy, (uz + taz * st1) / Jz)
    a2 = ((fbx + fax * sf2) / m, (fby + fay * sf2) / m, (fbz + faz * sf2) / m,
          (ux + tax * st2) / Jx, (uy + tay * st2) / Jy, (uz + taz * st2) / Jz)
    px, py, pz, v0x, v0y, v0z, q00, q01, q02, q10, q11, q12, q20, q21, q22, w0x, w0y, w0z = x
    e0vx, e0vy, e0vz, e000, e001, e002, e010, e011, e012, e020, e021, e022, e0wx, e0wy, e0wz = _stage_derivative(
        v0x, v0y, v0z, q00, q01, q02, q10, q11, q12, q20, q21, q22, w0x, w0y, w0z, a0, c)
    v1x, v1y, v1z = v0x + h2 * e0vx, v0y + h2 * e0vy, v0z + h2 * e0vz
    e1vx, e1vy, e1vz, e100, e101, e102, e110, e111, e112, e120, e121, e122, e1wx, e1wy, e1wz = _stage_derivative(
        v1x, v1y, v1z, q00 + h2 * e000, q01 + h2 * e001, q02 + h2 * e002, q10 + h2 * e010, q11 + h2 * e011,
        q12 + h2 * e012, q20 + h2 * e020, q21 + h2 * e021, q22 + h2 * e022,
        w0x + h2 * e0wx, w0y + h2 * e0wy, w0z + h2 * e0wz, a1, c)
    v2x, v2y, v2z = v0x + h2 * e1vx, v0y + h2 * e1vy, v0z + h2 * e1vz
    e2vx, e2vy, e2vz, e200, e201, e202, e210, e211, e212, e220, e221, e222, e2wx, e2wy, e2wz = _stage_derivative(
        v2x, v2y, v2z, q00 + h2 * e100, q01 + h2 * e101, q02 + h2 * e102, q10 + h2 * e110, q11 + h2 * e111,
        q12 + h2 * e112, q20 + h2 * e120, q21 + h2 * e121, q22 + h2 * e122,
        w0x + h2 * e1wx, w0y + h2 * e1wy, w0z + h2 * e1wz, a1, c)
    v3x, v3y, v3z = v0x + dt_s * e2vx, v0y + dt_s * e2vy, v0z + dt_s * e2vz
    e3vx, e3vy, e3vz, e300, e301, e302, e310, e311, e312, e320, e321, e322, e3wx, e3wy, e3wz = _stage_derivative(
        v3x, v3y, v3z, q00 + dt_s * e200, q01 + dt_s * e201, q02 + dt_s * e202, q10 + dt_s * e210,
        q11 + dt_s * e211, q12 + dt_s * e212, q20 + dt_s * e220, q21 + dt_s * e221, q22 + dt_s * e222,
        w0x + dt_s * e2wx, w0y + dt_s * e2wy, w0z + dt_s * e2wz, a2, c)
    # fmt: on
    y = (
        px + h6 * (v0x + 2.0 * (v1x + v2x) + v3x),
        py + h6 * (v0y + 2.0 * (v1y + v2y) + v3y),
        pz + h6 * (v0z + 2.0 * (v1z + v2z) + v3z),
        v0x + h6 * (e0vx + 2.0 * (e1vx + e2vx) + e3vx),
        v0y + h6 * (e0vy + 2.0 * (e1vy + e2vy) + e3vy),
        v0z + h6 * (e0vz + 2.0 * (e1vz + e2vz) + e3vz),
        q00 + h6 * (e000 + 2.0 * (e100 + e200) + e300),
        q01 + h6 * (e001 + 2.0 * (e101 + e201) + e301),
        q02 + h6 * (e002 + 2.0 * (e102 + e202) + e302),
        q10 + h6 * (e010 + 2.0 * (e110 + e210) + e310),
        q11 + h6 * (e011 + 2.0 * (e111 + e211) + e311),
        q12 + h6 * (e012 + 2.0 * (e112 + e212) + e312),
        q20 + h6 * (e020 + 2.0 * (e120 + e220) + e320),
        q21 + h6 * (e021 + 2.0 * (e121 + e221) + e321),
        q22 + h6 * (e022 + 2.0 * (e122 + e222) + e322),
        w0x + h6 * (e0wx + 2.0 * (e1wx + e2wx) + e3wx),
        w0y + h6 * (e0wy + 2.0 * (e1wy + e2wy) + e3wy),
        w0z + h6 * (e0wz + 2.0 * (e1wz + e2wz) + e3wz),
    )
    if not renormalize:
        return y
    return (*y[0:6], *orthonormalize(y[6:15]), *y[15:18])


def rk4_reference(t_s: float, x: State, u, dt_s: float, p: PlantParams) -> State:
    """RK4 over `f` the plain way: the reference that `rk4_step` must agree with."""
    h2 = 0.5 * dt_s
    fdist, tdist = p.force_disturbance_n, p.torque_disturbance_n_m
    fd0, td0 = fdist.at(t_s), tdist.at(t_s)
    fd1, td1 = fdist.at(t_s + h2), tdist.at(t_s + h2)
    fd2, td2 = fdist.at(t_s + dt_s), tdist.at(t_s + dt_s)
    k1 = _f(x, u, p, fd0, td0)
    k2 = _f([a + h2 * b for a, b in zip(x, k1)], u, p, fd1, td1)
    k3 = _f([a + h2 * b for a, b in zip(x, k2)], u, p, fd1, td1)
    k4 = _f([a + dt_s * b for a, b in zip(x, k3)], u, p, fd2, td2)
    h6 = dt_s / 6.0
    y = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
    R = orthonormalize(tuple(y[6:15]))
    return (*y[0:6], *R, *y[15:18])


def is_finite_state(x: State) -> bool:
    return all(math.isfinite(v) for v in x)
