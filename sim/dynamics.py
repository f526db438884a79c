"""The paper's rigid-body quadrotor plant, as a right-hand side f(t, x, u, params) and an RK4 step.

    dot(p) = v
    dot(v) = -(1/m) A v - g + (1/m) R e3 U1 + (1/m) d_F(t)
    dot(R) = R w^x
    J dot(w) = -w x J w + tau + d_tau(t)

World ENU (z up), body FLU, g = [0, 0, 9.8] entering as -g. The paper's force disturbance is given
in N (0.16 + 0.08 sin t per axis), so it enters divided by the true mass; its torque disturbance in
N m (0.001 + 0.0005 sin t per axis). The parameters' type, `PlantParams`, is the config's
(`offboard.plant_params`).

The state is a flat 18-tuple for speed: (px, py, pz, vx, vy, vz, R00..R22 row-major, wx, wy, wz).
`pack`/`unpack` convert to and from `PlantState`. After each RK4 step R is re-orthonormalised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.linalg import IDENTITY3, ZERO3, Mat3, Vec3, orthonormalize
from offboard.plant_params import PlantParams

State = tuple  # flat 18-tuple, see module docstring


@dataclass(frozen=True, slots=True)
class PlantState:
    pos_enu_m: Vec3 = ZERO3
    vel_enu_m_s: Vec3 = ZERO3
    R_enu_from_flu: Mat3 = IDENTITY3
    rate_flu_rad_s: Vec3 = ZERO3


def pack(s: PlantState) -> State:
    return (*s.pos_enu_m, *s.vel_enu_m_s, *s.R_enu_from_flu, *s.rate_flu_rad_s)


def unpack(x: State) -> PlantState:
    return PlantState(tuple(x[0:3]), tuple(x[3:6]), tuple(x[6:15]), tuple(x[15:18]))  # type: ignore[arg-type]


def f(t_s: float, x: State, u: tuple[float, float, float, float], p: PlantParams) -> State:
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


def rk4_step(t_s: float, x: State, u, dt_s: float, p: PlantParams, renormalize: bool = True) -> State:
    """One classical Runge-Kutta step of length dt_s with u held, R re-orthonormalised after
    (unless `renormalize` is False: RK4 drifts off SO(3) by ~1e-13 a step, so a caller stepping
    at 1 kHz may renormalise every few steps and save a tenth of the cost).

    The same arithmetic as `rk4_reference` (RK4 over `f`) written out per state component, which
    runs about twice as fast in CPython; `tests/test_dynamics.py` checks that the two agree. Stage
    k's variables carry the suffix _k; d* are derivatives (dp = v, so positions take no stages).
    """
    h2 = 0.5 * dt_s
    h6 = dt_s / 6.0
    m = p.mass_kg
    Jx, Jy, Jz = p.inertia_kg_m2
    cAx, cAy, cAz = p.drag_kg_s[0] / m, p.drag_kg_s[1] / m, p.drag_kg_s[2] / m
    cyz, czx, cxy = (Jy - Jz) / Jx, (Jz - Jx) / Jy, (Jx - Jy) / Jz
    g = p.gravity_m_s2
    T_m = u[0] / m
    # disturbance accelerations at the three distinct stage times t, t + dt/2, t + dt:
    # d(t) = bias + amplitude sin(omega t + phase), one sine per time when both share omega/phase
    fdist, tdist = p.force_disturbance_n, p.torque_disturbance_n_m
    fw, fph, tw, tph = fdist.omega_rad_s, fdist.phase_rad, tdist.omega_rad_s, tdist.phase_rad
    sf0, sf1, sf2 = math.sin(fw * t_s + fph), math.sin(fw * (t_s + h2) + fph), math.sin(fw * (t_s + dt_s) + fph)
    if fw == tw and fph == tph:
        st0, st1, st2 = sf0, sf1, sf2
    else:
        st0, st1, st2 = math.sin(tw * t_s + tph), math.sin(tw * (t_s + h2) + tph), math.sin(tw * (t_s + dt_s) + tph)
    (fbx, fby, fbz), (fax, fay, faz) = fdist.bias, fdist.amplitude
    (tbx, tby, tbz), (tax, tay, taz) = tdist.bias, tdist.amplitude
    a0x, a0y, a0z = (fbx + fax * sf0) / m, (fby + fay * sf0) / m, (fbz + faz * sf0) / m
    a1x, a1y, a1z = (fbx + fax * sf1) / m, (fby + fay * sf1) / m, (fbz + faz * sf1) / m
    a2x, a2y, a2z = (fbx + fax * sf2) / m, (fby + fay * sf2) / m, (fbz + faz * sf2) / m
    ux, uy, uz = u[1] + tbx, u[2] + tby, u[3] + tbz
    b0x, b0y, b0z = (ux + tax * st0) / Jx, (uy + tay * st0) / Jy, (uz + taz * st0) / Jz
    b1x, b1y, b1z = (ux + tax * st1) / Jx, (uy + tay * st1) / Jy, (uz + taz * st1) / Jz
    b2x, b2y, b2z = (ux + tax * st2) / Jx, (uy + tay * st2) / Jy, (uz + taz * st2) / Jz
    # fmt: off
    px_0, py_0, pz_0, vx_0, vy_0, vz_0, r00_0, r01_0, r02_0, r10_0, r11_0, r12_0, r20_0, r21_0, r22_0, wx_0, wy_0, wz_0 = x
    # fmt: on
    dvx_0 = a0x - cAx * vx_0 + r02_0 * T_m
    dvy_0 = a0y - cAy * vy_0 + r12_0 * T_m
    dvz_0 = a0z - cAz * vz_0 + r22_0 * T_m - g
    dr00_0 = r01_0 * wz_0 - r02_0 * wy_0
    dr01_0 = r02_0 * wx_0 - r00_0 * wz_0
    dr02_0 = r00_0 * wy_0 - r01_0 * wx_0
    dr10_0 = r11_0 * wz_0 - r12_0 * wy_0
    dr11_0 = r12_0 * wx_0 - r10_0 * wz_0
    dr12_0 = r10_0 * wy_0 - r11_0 * wx_0
    dr20_0 = r21_0 * wz_0 - r22_0 * wy_0
    dr21_0 = r22_0 * wx_0 - r20_0 * wz_0
    dr22_0 = r20_0 * wy_0 - r21_0 * wx_0
    dwx_0 = cyz * wy_0 * wz_0 + b0x
    dwy_0 = czx * wz_0 * wx_0 + b0y
    dwz_0 = cxy * wx_0 * wy_0 + b0z
    vx_1 = vx_0 + h2 * dvx_0
    vy_1 = vy_0 + h2 * dvy_0
    vz_1 = vz_0 + h2 * dvz_0
    r00_1 = r00_0 + h2 * dr00_0
    r01_1 = r01_0 + h2 * dr01_0
    r02_1 = r02_0 + h2 * dr02_0
    r10_1 = r10_0 + h2 * dr10_0
    r11_1 = r11_0 + h2 * dr11_0
    r12_1 = r12_0 + h2 * dr12_0
    r20_1 = r20_0 + h2 * dr20_0
    r21_1 = r21_0 + h2 * dr21_0
    r22_1 = r22_0 + h2 * dr22_0
    wx_1 = wx_0 + h2 * dwx_0
    wy_1 = wy_0 + h2 * dwy_0
    wz_1 = wz_0 + h2 * dwz_0
    dvx_1 = a1x - cAx * vx_1 + r02_1 * T_m
    dvy_1 = a1y - cAy * vy_1 + r12_1 * T_m
    dvz_1 = a1z - cAz * vz_1 + r22_1 * T_m - g
    dr00_1 = r01_1 * wz_1 - r02_1 * wy_1
    dr01_1 = r02_1 * wx_1 - r00_1 * wz_1
    dr02_1 = r00_1 * wy_1 - r01_1 * wx_1
    dr10_1 = r11_1 * wz_1 - r12_1 * wy_1
    dr11_1 = r12_1 * wx_1 - r10_1 * wz_1
    dr12_1 = r10_1 * wy_1 - r11_1 * wx_1
    dr20_1 = r21_1 * wz_1 - r22_1 * wy_1
    dr21_1 = r22_1 * wx_1 - r20_1 * wz_1
    dr22_1 = r20_1 * wy_1 - r21_1 * wx_1
    dwx_1 = cyz * wy_1 * wz_1 + b1x
    dwy_1 = czx * wz_1 * wx_1 + b1y
    dwz_1 = cxy * wx_1 * wy_1 + b1z
    vx_2 = vx_0 + h2 * dvx_1
    vy_2 = vy_0 + h2 * dvy_1
    vz_2 = vz_0 + h2 * dvz_1
    r00_2 = r00_0 + h2 * dr00_1
    r01_2 = r01_0 + h2 * dr01_1
    r02_2 = r02_0 + h2 * dr02_1
    r10_2 = r10_0 + h2 * dr10_1
    r11_2 = r11_0 + h2 * dr11_1
    r12_2 = r12_0 + h2 * dr12_1
    r20_2 = r20_0 + h2 * dr20_1
    r21_2 = r21_0 + h2 * dr21_1
    r22_2 = r22_0 + h2 * dr22_1
    wx_2 = wx_0 + h2 * dwx_1
    wy_2 = wy_0 + h2 * dwy_1
    wz_2 = wz_0 + h2 * dwz_1
    dvx_2 = a1x - cAx * vx_2 + r02_2 * T_m
    dvy_2 = a1y - cAy * vy_2 + r12_2 * T_m
    dvz_2 = a1z - cAz * vz_2 + r22_2 * T_m - g
    dr00_2 = r01_2 * wz_2 - r02_2 * wy_2
    dr01_2 = r02_2 * wx_2 - r00_2 * wz_2
    dr02_2 = r00_2 * wy_2 - r01_2 * wx_2
    dr10_2 = r11_2 * wz_2 - r12_2 * wy_2
    dr11_2 = r12_2 * wx_2 - r10_2 * wz_2
    dr12_2 = r10_2 * wy_2 - r11_2 * wx_2
    dr20_2 = r21_2 * wz_2 - r22_2 * wy_2
    dr21_2 = r22_2 * wx_2 - r20_2 * wz_2
    dr22_2 = r20_2 * wy_2 - r21_2 * wx_2
    dwx_2 = cyz * wy_2 * wz_2 + b1x
    dwy_2 = czx * wz_2 * wx_2 + b1y
    dwz_2 = cxy * wx_2 * wy_2 + b1z
    vx_3 = vx_0 + dt_s * dvx_2
    vy_3 = vy_0 + dt_s * dvy_2
    vz_3 = vz_0 + dt_s * dvz_2
    r00_3 = r00_0 + dt_s * dr00_2
    r01_3 = r01_0 + dt_s * dr01_2
    r02_3 = r02_0 + dt_s * dr02_2
    r10_3 = r10_0 + dt_s * dr10_2
    r11_3 = r11_0 + dt_s * dr11_2
    r12_3 = r12_0 + dt_s * dr12_2
    r20_3 = r20_0 + dt_s * dr20_2
    r21_3 = r21_0 + dt_s * dr21_2
    r22_3 = r22_0 + dt_s * dr22_2
    wx_3 = wx_0 + dt_s * dwx_2
    wy_3 = wy_0 + dt_s * dwy_2
    wz_3 = wz_0 + dt_s * dwz_2
    dvx_3 = a2x - cAx * vx_3 + r02_3 * T_m
    dvy_3 = a2y - cAy * vy_3 + r12_3 * T_m
    dvz_3 = a2z - cAz * vz_3 + r22_3 * T_m - g
    dr00_3 = r01_3 * wz_3 - r02_3 * wy_3
    dr01_3 = r02_3 * wx_3 - r00_3 * wz_3
    dr02_3 = r00_3 * wy_3 - r01_3 * wx_3
    dr10_3 = r11_3 * wz_3 - r12_3 * wy_3
    dr11_3 = r12_3 * wx_3 - r10_3 * wz_3
    dr12_3 = r10_3 * wy_3 - r11_3 * wx_3
    dr20_3 = r21_3 * wz_3 - r22_3 * wy_3
    dr21_3 = r22_3 * wx_3 - r20_3 * wz_3
    dr22_3 = r20_3 * wy_3 - r21_3 * wx_3
    dwx_3 = cyz * wy_3 * wz_3 + b2x
    dwy_3 = czx * wz_3 * wx_3 + b2y
    dwz_3 = cxy * wx_3 * wy_3 + b2z
    y = (
        px_0 + h6 * (vx_0 + 2.0 * (vx_1 + vx_2) + vx_3),
        py_0 + h6 * (vy_0 + 2.0 * (vy_1 + vy_2) + vy_3),
        pz_0 + h6 * (vz_0 + 2.0 * (vz_1 + vz_2) + vz_3),
        vx_0 + h6 * (dvx_0 + 2.0 * (dvx_1 + dvx_2) + dvx_3),
        vy_0 + h6 * (dvy_0 + 2.0 * (dvy_1 + dvy_2) + dvy_3),
        vz_0 + h6 * (dvz_0 + 2.0 * (dvz_1 + dvz_2) + dvz_3),
        r00_0 + h6 * (dr00_0 + 2.0 * (dr00_1 + dr00_2) + dr00_3),
        r01_0 + h6 * (dr01_0 + 2.0 * (dr01_1 + dr01_2) + dr01_3),
        r02_0 + h6 * (dr02_0 + 2.0 * (dr02_1 + dr02_2) + dr02_3),
        r10_0 + h6 * (dr10_0 + 2.0 * (dr10_1 + dr10_2) + dr10_3),
        r11_0 + h6 * (dr11_0 + 2.0 * (dr11_1 + dr11_2) + dr11_3),
        r12_0 + h6 * (dr12_0 + 2.0 * (dr12_1 + dr12_2) + dr12_3),
        r20_0 + h6 * (dr20_0 + 2.0 * (dr20_1 + dr20_2) + dr20_3),
        r21_0 + h6 * (dr21_0 + 2.0 * (dr21_1 + dr21_2) + dr21_3),
        r22_0 + h6 * (dr22_0 + 2.0 * (dr22_1 + dr22_2) + dr22_3),
        wx_0 + h6 * (dwx_0 + 2.0 * (dwx_1 + dwx_2) + dwx_3),
        wy_0 + h6 * (dwy_0 + 2.0 * (dwy_1 + dwy_2) + dwy_3),
        wz_0 + h6 * (dwz_0 + 2.0 * (dwz_1 + dwz_2) + dwz_3),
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
    R = orthonormalize(y[6:15])
    return (*y[0:6], *R, *y[15:18])


def is_finite_state(x: State) -> bool:
    return all(math.isfinite(v) for v in x)
