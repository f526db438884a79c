"""Thrust vector and desired yaw to collective thrust and desired rotation, with a tilt limit.

The paper extracts U1, phi_d and theta_d from nu_p with

    phi_d   = atan((nu1 sin psi - nu2 cos psi) / nu3)
    theta_d = asin((nu1 cos psi + nu2 sin psi) / |nu|)

which are exact for the Euler order R = Rz(psi) Rx(phi) Ry(theta) (not the aerospace ZYX) and
singular when nu3 -> 0. Here the rotation is built directly from the thrust direction instead,
with no Euler angles:

    b3 = F / |F|,  b2c = (-sin psi_d, cos psi_d, 0),  b1 = (b2c x b3)/|b2c x b3|,  b2 = b3 x b1

so that R_d = [b1 b2 b3] has exactly b3 along the (limited) thrust and a ZYX yaw exactly psi_d.
(Projecting b1c = (cos psi, sin psi, 0) onto the plane normal to b3 instead gives a yaw that differs
from psi_d by a term of order tilt^2.) The construction is singular only for b3 horizontal, which
the tilt limit (< 90 deg) excludes.

Tilt limit: the vertical component of F is kept (altitude has priority) and the horizontal part is
scaled down to |F_h| <= F_z tan(max_tilt). Thrust limits: F_z >= thrust_min (no downward or zero
thrust is ever commanded), |F| <= thrust_max by shortening the horizontal part first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.linalg import Mat3, Vec3, cross, from_columns, mat_T_vec, normalize
from offboard.control.types import AttitudeThrustCommand


@dataclass(frozen=True, slots=True)
class ThrustLimits:
    """max_tilt_rad: largest angle between body z and world up; thrust_min_n / thrust_max_n: range
    of the collective thrust command in N."""

    max_tilt_rad: float = math.radians(45.0)
    thrust_min_n: float = 0.5
    thrust_max_n: float = 60.0


@dataclass(frozen=True, slots=True)
class LimitedThrust:
    thrust_enu_n: Vec3
    tilt_limited: bool
    thrust_limited: bool


def limit_thrust_vector(force_enu_n: Vec3, limits: ThrustLimits) -> LimitedThrust:
    """Apply the vertical floor, the tilt limit and the magnitude limit to a thrust vector."""
    fx, fy, fz = force_enu_n
    thrust_limited = False
    if fz < limits.thrust_min_n:
        fz = limits.thrust_min_n
        thrust_limited = True
    horizontal = math.hypot(fx, fy)
    max_horizontal = fz * math.tan(limits.max_tilt_rad)
    tilt_limited = horizontal > max_horizontal
    if tilt_limited:
        k = max_horizontal / horizontal
        fx, fy, horizontal = fx * k, fy * k, max_horizontal
    if fz * fz + horizontal * horizontal > limits.thrust_max_n**2:
        thrust_limited = True
        if fz >= limits.thrust_max_n:
            fx, fy, fz = 0.0, 0.0, limits.thrust_max_n
        else:
            k = math.sqrt(limits.thrust_max_n**2 - fz * fz) / horizontal
            fx, fy = fx * k, fy * k
    return LimitedThrust((fx, fy, fz), tilt_limited, thrust_limited)


def rotation_from_thrust_and_yaw(b3: Vec3, yaw_enu_rad: float) -> Mat3:
    """R_enu_from_flu with body z along the unit vector b3 and ZYX yaw exactly yaw_enu_rad."""
    b2c = (-math.sin(yaw_enu_rad), math.cos(yaw_enu_rad), 0.0)
    b1 = normalize(cross(b2c, b3))
    b2 = cross(b3, b1)
    return from_columns(b1, b2, b3)


def attitude_thrust_from_force(
    force_enu_n: Vec3,
    yaw_enu_rad: float,
    yaw_rate_rad_s: float,
    yaw_acc_rad_s2: float,
    limits: ThrustLimits,
) -> tuple[AttitudeThrustCommand, LimitedThrust]:
    """(U1 = |F_limited|, R_d, yaw-rate feed-forward) from a desired thrust vector in ENU.

    The feed-forward body rate is the desired yaw rate about world up, expressed in the desired
    body frame (the tilt-rate part is left to the attitude feedback)."""
    limited = limit_thrust_vector(force_enu_n, limits)
    f = limited.thrust_enu_n
    thrust_n = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    R_d = rotation_from_thrust_and_yaw((f[0] / thrust_n, f[1] / thrust_n, f[2] / thrust_n), yaw_enu_rad)
    rate_d = mat_T_vec(R_d, (0.0, 0.0, yaw_rate_rad_s))
    rate_dot_d = mat_T_vec(R_d, (0.0, 0.0, yaw_acc_rad_s2))
    return AttitudeThrustCommand(thrust_n, R_d, rate_d, rate_dot_d), limited


def paper_roll_pitch(nu: Vec3, yaw_rad: float) -> tuple[float, float]:
    """The paper's phi_d, theta_d formulas (for comparison in tests; singular at nu3 = 0)."""
    n = math.sqrt(nu[0] ** 2 + nu[1] ** 2 + nu[2] ** 2)
    phi = math.atan((nu[0] * math.sin(yaw_rad) - nu[1] * math.cos(yaw_rad)) / nu[2])
    theta = math.asin((nu[0] * math.cos(yaw_rad) + nu[1] * math.sin(yaw_rad)) / n)
    return phi, theta
