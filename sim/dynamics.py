"""The paper's rigid-body quadrotor plant, as a right-hand side f(t, x, u, params) and an RK4 step.

    dot(p) = v
    dot(v) = -(1/m) A v - g + (1/m) R e3 U1 + (1/m) d_F(t)
    dot(R) = R w^x
    J dot(w) = -w x J w + tau + d_tau(t)

World ENU (z up), body FLU, g = [0, 0, 9.8] entering as -g. The paper's force disturbance is given
in N (0.16 + 0.08 sin t per axis), so it enters divided by the true mass; its torque disturbance in
N m (0.001 + 0.0005 sin t per axis).

The state is a flat 18-tuple for speed: (px, py, pz, vx, vy, vz, R00..R22 row-major, wx, wy, wz).
`pack`/`unpack` convert to and from `PlantState`. After each RK4 step R is re-orthonormalised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.linalg import IDENTITY3, ZERO3, Mat3, Vec3, orthonormalize

State = tuple  # flat 18-tuple, see module docstring


@dataclass(frozen=True, slots=True)
class SinusoidalDisturbance:
    """d(t) = bias + amplitude sin(omega t + phase), per axis, in the unit of its use (N or N m)."""

    bias: Vec3 = ZERO3
    amplitude: Vec3 = ZERO3
    omega_rad_s: float = 1.0
    phase_rad: float = 0.0

    def at(self, t_s: float) -> Vec3:
        s = math.sin(self.omega_rad_s * t_s + self.phase_rad)
        b, a = self.bias, self.amplitude
        return (b[0] + a[0] * s, b[1] + a[1] * s, b[2] + a[2] * s)

    def scaled(self, k: float) -> "SinusoidalDisturbance":
        return SinusoidalDisturbance(
            tuple(k * x for x in self.bias), tuple(k * x for x in self.amplitude),  # type: ignore[arg-type]
            self.omega_rad_s, self.phase_rad,
        )


@dataclass(frozen=True, slots=True)
class PlantParams:
    """The true vehicle: mass (kg), diag inertia (kg m^2, FLU), diag drag A (N per m/s, ENU),
    gravity (m/s^2), force disturbance (N, ENU), torque disturbance (N m, FLU)."""

    mass_kg: float = 1.6
    inertia_kg_m2: Vec3 = (0.0048, 0.008, 0.008)
    drag_kg_s: Vec3 = (0.0005, 0.0005, 0.0005)
    gravity_m_s2: float = 9.8
    force_disturbance_n: SinusoidalDisturbance = SinusoidalDisturbance()
    torque_disturbance_n_m: SinusoidalDisturbance = SinusoidalDisturbance()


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
    vx, vy, vz = x[3], x[4], x[5]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = x[6:15]
    wx, wy, wz = x[15], x[16], x[17]
    m = p.mass_kg
    A = p.drag_kg_s
    fd = p.force_disturbance_n.at(t_s)
    td = p.torque_disturbance_n_m.at(t_s)
    thrust_over_m = u[0] / m
    ax = (-A[0] * vx + fd[0]) / m + r02 * thrust_over_m
    ay = (-A[1] * vy + fd[1]) / m + r12 * thrust_over_m
    az = (-A[2] * vz + fd[2]) / m + r22 * thrust_over_m - p.gravity_m_s2
    # dot(R) = R hat(w), hat(w) = [[0,-wz,wy],[wz,0,-wx],[-wy,wx,0]]
    dr00 = r01 * wz - r02 * wy
    dr01 = -r00 * wz + r02 * wx
    dr02 = r00 * wy - r01 * wx
    dr10 = r11 * wz - r12 * wy
    dr11 = -r10 * wz + r12 * wx
    dr12 = r10 * wy - r11 * wx
    dr20 = r21 * wz - r22 * wy
    dr21 = -r20 * wz + r22 * wx
    dr22 = r20 * wy - r21 * wx
    Jx, Jy, Jz = p.inertia_kg_m2
    # J dot(w) = -w x (J w) + tau + d_tau
    dwx = ((Jy - Jz) * wy * wz + u[1] + td[0]) / Jx
    dwy = ((Jz - Jx) * wz * wx + u[2] + td[1]) / Jy
    dwz = ((Jx - Jy) * wx * wy + u[3] + td[2]) / Jz
    return (vx, vy, vz, ax, ay, az,
            dr00, dr01, dr02, dr10, dr11, dr12, dr20, dr21, dr22,
            dwx, dwy, dwz)


def rk4_step(t_s: float, x: State, u, dt_s: float, p: PlantParams) -> State:
    """One classical Runge-Kutta step of length dt_s with u held, R re-orthonormalised after."""
    h2 = 0.5 * dt_s
    k1 = f(t_s, x, u, p)
    k2 = f(t_s + h2, tuple(a + h2 * b for a, b in zip(x, k1)), u, p)
    k3 = f(t_s + h2, tuple(a + h2 * b for a, b in zip(x, k2)), u, p)
    k4 = f(t_s + dt_s, tuple(a + dt_s * b for a, b in zip(x, k3)), u, p)
    h6 = dt_s / 6.0
    y = tuple(a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4))
    R = orthonormalize(y[6:15])
    return (*y[0:6], *R, *y[15:18])


def is_finite_state(x: State) -> bool:
    return all(math.isfinite(v) for v in x)
