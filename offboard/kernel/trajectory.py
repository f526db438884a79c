"""offboard.reference.trajectory's references, operation for operation, as one flat 12-tuple (pos 3, vel 3,
acc 3, yaw, yaw rate, yaw acceleration). base(p, kind_slot, k, t): a reference whose kind is
p[kind_slot] and whose numbers start at p[k] (TRAJ_SIZE of them): paper: ax, ay, w, az, kz,
a_psi, w_psi; hover: center 3, yaw; circle: center 3, r, w, yaw, follows; figure-eight: center 3,
a, b, w, yaw. reference_at(p, t): the runner's phase reference (layout.REF_*): a base one, or
Shifted, or a Blend of two of those, sampled at t - REF_T0, its yaw moved by REF_YAW_OFFSET."""

from __future__ import annotations

import math

from offboard.kernel.jit import kernel
from offboard.kernel.layout import (
    REF_A,
    REF_B,
    REF_BLEND,
    REF_BLEND_DURATION,
    REF_BLEND_T0,
    REF_T0,
    REF_YAW_OFFSET,
    THREE,
    TRAJ_CIRCLE,
    TRAJ_HOVER,
    TRAJ_PAPER,
    TWO,
)


@kernel
def _paper(p, j: int, t: float):
    ax, ay, w, amp_z, k, a, wy = p[j], p[j + 1], p[j + 2], p[j + 3], p[j + 4], p[j + 5], p[j + 6]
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
def _circle(p, j: int, t: float):
    cx, cy, cz, r, w, yaw0 = p[j], p[j + 1], p[j + 2], p[j + 3], p[j + 4], p[j + 5]
    s, c = math.sin(w * t), math.cos(w * t)
    if p[j + 6]:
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
def _figure_eight(p, j: int, t: float):
    cx, cy, cz, a, b, w, yaw = p[j], p[j + 1], p[j + 2], p[j + 3], p[j + 4], p[j + 5], p[j + 6]
    s1, c1 = math.sin(w * t), math.cos(w * t)
    s2, c2 = math.sin(2.0 * w * t), math.cos(2.0 * w * t)
    return (
        cx + a * s1, cy + 0.5 * b * s2, cz,
        a * w * c1, b * w * c2, 0.0,
        -a * w * w * s1, -2.0 * b * w * w * s2, 0.0,
        yaw, 0.0, 0.0,
    )  # fmt: skip


@kernel
def base(p, kind_slot: int, j: int, t: float):
    """The reference of kind p[kind_slot] with its numbers from p[j], at t."""
    kind = p[kind_slot]
    if kind == TRAJ_PAPER:
        return _paper(p, j, t)
    if kind == TRAJ_HOVER:
        return (p[j], p[j + 1], p[j + 2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, p[j + 3], 0.0, 0.0)
    if kind == TRAJ_CIRCLE:
        return _circle(p, j, t)
    return _figure_eight(p, j, t)


@kernel
def _part(p, k: int, t: float):
    """One side of a blend (or the reference): a base reference at k (REF_PART_* offsets), or
    trajectory.Shifted of one."""
    if p[k + 1] == 0.0:
        return base(p, k, k + 6, t)
    r = base(p, k, k + 6, t - p[k + 5])
    return (r[0] + p[k + 2], r[1] + p[k + 3], r[2] + p[k + 4], r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11])


@kernel
def _smoothstep5(p, u: float):
    """trajectory._smoothstep5 (u ** 3 and (1 - u) ** 2 as CPython computes them: libm's pow)."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    return (
        math.pow(u, p[THREE]) * (10 - 15 * u + 6 * u * u),
        30 * u * u * math.pow(1 - u, p[TWO]),
        60 * u * (1 - u) * (1 - 2 * u),
    )


@kernel
def _mix(a, b, i: int, j: int, k: int, s: float, ds: float, dds: float):
    """trajectory.Blend's mix of (position i, velocity j, acceleration k)."""
    pa, pb, va, vb, aa, ab = a[i], b[i], a[j], b[j], a[k], b[k]
    return (
        pa + s * (pb - pa),
        va + s * (vb - va) + ds * (pb - pa),
        aa + s * (ab - aa) + 2 * ds * (vb - va) + dds * (pb - pa),
    )


@kernel
def _blend(p, t: float):
    """trajectory.Blend.sample."""
    d = p[REF_BLEND_DURATION]
    u = (t - p[REF_BLEND_T0]) / d
    if u <= 0.0:
        return _part(p, REF_A, t)
    if u >= 1.0:
        return _part(p, REF_B, t)
    a, b = _part(p, REF_A, t), _part(p, REF_B, t)
    s, ds, dds = _smoothstep5(p, u)
    ds /= d
    dds /= math.pow(d, p[TWO])
    x, y, z, yaw = _mix(a, b, 0, 3, 6, s, ds, dds), _mix(a, b, 1, 4, 7, s, ds, dds), _mix(a, b, 2, 5, 8, s, ds, dds), \
        _mix(a, b, 9, 10, 11, s, ds, dds)  # fmt: skip
    return (x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2], yaw[0], yaw[1], yaw[2])


@kernel
def reference_at(p, t: float):
    """The runner's phase reference at flight time t (offboard.runner.flight.PhaseReference)."""
    tt = t - p[REF_T0]
    r = _blend(p, tt) if p[REF_BLEND] != 0.0 else _part(p, REF_A, tt)
    off = p[REF_YAW_OFFSET]
    if off == 0.0:
        return r
    return (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9] + off, r[10], r[11])


@kernel
def mixed(p, t0: float, t1: float, t2: float):
    """compensation._mixed_reference of reference_at: axis i at t_i, yaw at x's time."""
    rx = reference_at(p, t0)
    ry = rx if t1 == t0 else reference_at(p, t1)
    rz = rx if t2 == t0 else reference_at(p, t2)
    return (rx[0], ry[1], rz[2], rx[3], ry[4], rz[5], rx[6], ry[7], rz[8], rx[9], rx[10], rx[11])
