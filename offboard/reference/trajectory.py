"""Reference trajectories with analytic first and second derivatives, world ENU, m and rad.

Each reference is a frozen dataclass with `sample(t_s) -> ReferenceSample`. `Shifted` moves one by
an offset (bounds and references are relative to the take-off point); `Blend` joins two with a
quintic smoothstep, used to go from where the vehicle is into a trajectory without a jump.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Protocol

from offboard.control.linalg import ZERO3, Vec3
from offboard.control.types import ReferenceSample


class Reference(Protocol):
    """Anything with `sample(t_s) -> ReferenceSample` (t_s in s from the reference's start)."""

    def sample(self, t_s: float) -> ReferenceSample: ...


@dataclass(frozen=True, slots=True)
class PaperTrajectory:
    """x_d = ax sin(w t), y_d = ay cos(w t), z_d = az atan(kz t), psi_d = apsi sin(wpsi t).

    Defaults are the paper's: 2 sin 0.5t, 1.5 cos 0.5t, atan 0.1t, 0.1 sin 0.1t."""

    amplitude_x_m: float = 2.0
    amplitude_y_m: float = 1.5
    omega_rad_s: float = 0.5
    amplitude_z_m: float = 1.0
    rate_z_1_s: float = 0.1
    yaw_amplitude_rad: float = 0.1
    yaw_omega_rad_s: float = 0.1

    def sample(self, t_s: float) -> ReferenceSample:
        w = self.omega_rad_s
        s, c = math.sin(w * t_s), math.cos(w * t_s)
        ax, ay = self.amplitude_x_m, self.amplitude_y_m
        k = self.rate_z_1_s
        kt = k * t_s
        den = 1.0 + kt * kt
        z = self.amplitude_z_m * math.atan(kt)
        vz = self.amplitude_z_m * k / den
        az = -2.0 * self.amplitude_z_m * k * k * kt / (den * den)
        wy = self.yaw_omega_rad_s
        sy, cy = math.sin(wy * t_s), math.cos(wy * t_s)
        a = self.yaw_amplitude_rad
        return ReferenceSample(
            (ax * s, ay * c, z),
            (ax * w * c, -ay * w * s, vz),
            (-ax * w * w * s, -ay * w * w * c, az),
            a * sy,
            a * wy * cy,
            -a * wy * wy * sy,
        )


@dataclass(frozen=True, slots=True)
class Hover:
    """Hold a point and a yaw."""

    pos_enu_m: Vec3 = ZERO3
    yaw_enu_rad: float = 0.0

    def sample(self, t_s: float) -> ReferenceSample:
        return ReferenceSample(self.pos_enu_m, ZERO3, ZERO3, self.yaw_enu_rad)


@dataclass(frozen=True, slots=True)
class Circle:
    """A horizontal circle of radius r about center at angular rate w, heading held (or along the
    tangent when `yaw_follows` is set)."""

    center_enu_m: Vec3 = (0.0, 0.0, 1.0)
    radius_m: float = 1.0
    omega_rad_s: float = 0.5
    yaw_enu_rad: float = 0.0
    yaw_follows: bool = False

    def sample(self, t_s: float) -> ReferenceSample:
        r, w = self.radius_m, self.omega_rad_s
        s, c = math.sin(w * t_s), math.cos(w * t_s)
        cx, cy, cz = self.center_enu_m
        if self.yaw_follows:
            yaw, yaw_rate = self.yaw_enu_rad + w * t_s + math.copysign(0.5 * math.pi, w), w
        else:
            yaw, yaw_rate = self.yaw_enu_rad, 0.0
        return ReferenceSample(
            (cx + r * c, cy + r * s, cz),
            (-r * w * s, r * w * c, 0.0),
            (-r * w * w * c, -r * w * w * s, 0.0),
            yaw,
            yaw_rate,
            0.0,
        )


@dataclass(frozen=True, slots=True)
class FigureEight:
    """A horizontal lemniscate of Gerono: x = a sin(w t), y = b sin(2 w t) / 2 about center."""

    center_enu_m: Vec3 = (0.0, 0.0, 1.0)
    half_length_m: float = 1.5
    half_width_m: float = 1.0
    omega_rad_s: float = 0.4
    yaw_enu_rad: float = 0.0

    def sample(self, t_s: float) -> ReferenceSample:
        a, b, w = self.half_length_m, self.half_width_m, self.omega_rad_s
        s1, c1 = math.sin(w * t_s), math.cos(w * t_s)
        s2, c2 = math.sin(2 * w * t_s), math.cos(2 * w * t_s)
        cx, cy, cz = self.center_enu_m
        return ReferenceSample(
            (cx + a * s1, cy + 0.5 * b * s2, cz),
            (a * w * c1, b * w * c2, 0.0),
            (-a * w * w * s1, -2.0 * b * w * w * s2, 0.0),
            self.yaw_enu_rad,
        )


@dataclass(frozen=True, slots=True)
class Shifted:
    """`inner` moved by `offset_enu_m` and started `t0_s` later."""

    inner: Reference
    offset_enu_m: Vec3 = ZERO3
    t0_s: float = 0.0

    def sample(self, t_s: float) -> ReferenceSample:
        r = self.inner.sample(t_s - self.t0_s)
        o = self.offset_enu_m
        return ReferenceSample(
            (r.pos_enu_m[0] + o[0], r.pos_enu_m[1] + o[1], r.pos_enu_m[2] + o[2]),
            r.vel_enu_m_s,
            r.acc_enu_m_s2,
            r.yaw_enu_rad,
            r.yaw_rate_rad_s,
            r.yaw_acc_rad_s2,
        )


def _smoothstep5(u: float) -> tuple[float, float, float]:
    """s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1] and its first two derivatives in u."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    return (u**3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2, 60 * u * (1 - u) * (1 - 2 * u))


@dataclass(frozen=True, slots=True)
class Blend:
    """(1 - s) first + s second, s a quintic smoothstep from t0_s over duration_s: position,
    velocity and acceleration stay continuous. Yaw blends the same way (no wrap handling needed
    as long as both yaws are within pi of each other)."""

    first: Reference
    second: Reference
    t0_s: float
    duration_s: float

    def sample(self, t_s: float) -> ReferenceSample:
        u = (t_s - self.t0_s) / self.duration_s
        if u <= 0.0:
            return self.first.sample(t_s)
        if u >= 1.0:
            return self.second.sample(t_s)
        a, b = self.first.sample(t_s), self.second.sample(t_s)
        s, ds, dds = _smoothstep5(u)
        ds /= self.duration_s
        dds /= self.duration_s**2

        def mix(pa, pb, va, vb, aa, ab):
            p = pa + s * (pb - pa)
            v = va + s * (vb - va) + ds * (pb - pa)
            acc = aa + s * (ab - aa) + 2 * ds * (vb - va) + dds * (pb - pa)
            return p, v, acc

        comps = [
            mix(
                a.pos_enu_m[i], b.pos_enu_m[i], a.vel_enu_m_s[i], b.vel_enu_m_s[i], a.acc_enu_m_s2[i], b.acc_enu_m_s2[i]
            )
            for i in range(3)
        ]
        yaw = mix(a.yaw_enu_rad, b.yaw_enu_rad, a.yaw_rate_rad_s, b.yaw_rate_rad_s, a.yaw_acc_rad_s2, b.yaw_acc_rad_s2)
        x, y, z = comps
        return ReferenceSample(
            (x[0], y[0], z[0]),
            (x[1], y[1], z[1]),
            (x[2], y[2], z[2]),
            yaw[0],
            yaw[1],
            yaw[2],
        )


@dataclass(frozen=True, slots=True)
class ReferenceExtent:
    """A reference's extremes over a flight: position (min, max) per axis, ENU m; the largest
    horizontal acceleration and the (min, max) vertical acceleration, m/s^2."""

    position_enu_m: tuple[Vec3, Vec3]
    horizontal_acc_max_m_s2: float
    vertical_acc_m_s2: tuple[float, float]


def extent(reference: Reference, duration_s: float, step_s: float = 0.01) -> tuple[Vec3, Vec3]:
    """(min, max) of the reference position over [0, duration_s] (reference_extent's)."""
    return reference_extent(reference, duration_s, step_s).position_enu_m


def reference_extent(reference: Reference, duration_s: float, step_s: float = 0.01) -> ReferenceExtent:
    """The reference's extremes over [0, duration_s], sampled every step_s in one pass (an hour's
    reference is 360,000 samples); the position exactly for a reference that computes its own
    (`position_extent(t0_s, t1_s)`: a path from a file, whose polynomials can overshoot between
    samples). Cached by value for hashable (frozen) references: a campaign loads a config per
    flight, each checking the same reference."""
    if not isinstance(reference, Hashable):
        return _sampled(reference, duration_s, step_s)
    try:
        return _cached(reference, duration_s, step_s)
    except TypeError:  # hashable by type, not by value (a frozen dataclass holding a list)
        return _sampled(reference, duration_s, step_s)


@functools.lru_cache(maxsize=64)
def _cached(reference: Hashable, duration_s: float, step_s: float) -> ReferenceExtent:
    return _sampled(reference, duration_s, step_s)


def _sampled(reference, duration_s: float, step_s: float) -> ReferenceExtent:
    lo, hi = [math.inf] * 3, [-math.inf] * 3
    a_h, a_z_lo, a_z_hi = 0.0, math.inf, -math.inf
    for k in range(int(round(duration_s / step_s)) + 1):
        smp = reference.sample(k * step_s)
        p, a = smp.pos_enu_m, smp.acc_enu_m_s2
        for i in range(3):
            lo[i], hi[i] = min(lo[i], p[i]), max(hi[i], p[i])
        a_h, a_z_lo, a_z_hi = max(a_h, math.hypot(a[0], a[1])), min(a_z_lo, a[2]), max(a_z_hi, a[2])
    exact = getattr(reference, "position_extent", None)
    position = exact(0.0, duration_s) if exact is not None else (tuple(lo), tuple(hi))
    return ReferenceExtent(position, a_h, (a_z_lo, a_z_hi))  # type: ignore[arg-type]  # 3 per axis
