"""offboard.trajectory's references, operation for operation: sample(p, t) -> (pos 3, vel 3,
acc 3, yaw, yaw rate, yaw acceleration) as one flat 12-tuple. TRAJ slots per kind:
paper: ax, ay, w, az, kz, a_psi, w_psi; hover: center 3, yaw; circle: center 3, r, w, yaw,
follows; figure-eight: center 3, a, b, w, yaw."""

from __future__ import annotations

import math

from sim.kernel.jit import kernel
from sim.kernel.layout import TRAJ, TRAJ_CIRCLE, TRAJ_HOVER, TRAJ_KIND, TRAJ_PAPER


@kernel
def _paper(p, t: float):
    ax, ay, w, amp_z, k, a, wy = p[TRAJ], p[TRAJ + 1], p[TRAJ + 2], p[TRAJ + 3], p[TRAJ + 4], p[TRAJ + 5], p[TRAJ + 6]
    s, c = math.sin(w * t), math.cos(w * t)
    kt = k * t
    den = 1.0 + kt * kt
    z = amp_z * math.atan(kt)
    vz = amp_z * k / den
    az = -2.0 * amp_z * k * k * kt / (den * den)
    sy, cy = math.sin(wy * t), math.cos(wy * t)
    return (
        ax * s, ay * c, z,
        ax * w * c, -ay * w * s, vz,
        -ax * w * w * s, -ay * w * w * c, az,
        a * sy, a * wy * cy, -a * wy * wy * sy,
    )  # fmt: skip


@kernel
def _circle(p, t: float):
    cx, cy, cz, r, w, yaw0 = p[TRAJ], p[TRAJ + 1], p[TRAJ + 2], p[TRAJ + 3], p[TRAJ + 4], p[TRAJ + 5]
    s, c = math.sin(w * t), math.cos(w * t)
    if p[TRAJ + 6]:
        yaw, yaw_rate = yaw0 + w * t + math.copysign(0.5 * math.pi, w), w
    else:
        yaw, yaw_rate = yaw0, 0.0
    return (
        cx + r * c, cy + r * s, cz,
        -r * w * s, r * w * c, 0.0,
        -r * w * w * c, -r * w * w * s, 0.0,
        yaw, yaw_rate, 0.0,
    )  # fmt: skip


@kernel
def _figure_eight(p, t: float):
    cx, cy, cz, a, b, w, yaw = p[TRAJ], p[TRAJ + 1], p[TRAJ + 2], p[TRAJ + 3], p[TRAJ + 4], p[TRAJ + 5], p[TRAJ + 6]
    s1, c1 = math.sin(w * t), math.cos(w * t)
    s2, c2 = math.sin(2.0 * w * t), math.cos(2.0 * w * t)
    return (
        cx + a * s1, cy + 0.5 * b * s2, cz,
        a * w * c1, b * w * c2, 0.0,
        -a * w * w * s1, -2.0 * b * w * w * s2, 0.0,
        yaw, 0.0, 0.0,
    )  # fmt: skip


@kernel
def sample(p, t: float):
    kind = p[TRAJ_KIND]
    if kind == TRAJ_PAPER:
        return _paper(p, t)
    if kind == TRAJ_HOVER:
        return (p[TRAJ], p[TRAJ + 1], p[TRAJ + 2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, p[TRAJ + 3], 0.0, 0.0)
    if kind == TRAJ_CIRCLE:
        return _circle(p, t)
    return _figure_eight(p, t)
