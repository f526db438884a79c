"""Moving corridors: position bounds that are functions of time (issue 11, item 2).

A corridor is a centre c(t) and a half width w(t) per axis, world ENU, m; its walls are

    lower(t) = c(t) - w(t),   upper(t) = c(t) + w(t),

with their first and second time derivatives, which the barrier law needs (`barrier` derives the
transform with moving bounds, `position` the law and its Lyapunov function). Two centres:

- `MovingBox`: c(t) = c0 + v t + a sin(omega t) per axis (a box that drifts and/or sways);
- `Tube`: c(t) = the reference's position, so the reference is always centred and the half
  width is the room the vehicle has around it.

Both take a `WidthSchedule`: w0 until start_s, then a quintic (C2: continuous rate and
acceleration) to factor * w0 over duration_s, then constant; factor 1 keeps w0. `bounds_at(t)` is
the `PositionBounds` the law flies at t (with the walls' rates and accelerations);
`with_corridor(params, corridor, t)` is the outer loop's parameters at t. Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from offboard.control.barrier import BarrierForm, PositionBounds
from offboard.control.linalg import ZERO3, Vec3
from offboard.control.outer_loop import OuterParams
from offboard.control.types import ReferenceSample


class ReferenceLike(Protocol):
    def sample(self, t_s: float) -> ReferenceSample: ...


@dataclass(frozen=True, slots=True)
class WidthSchedule:
    """Half width per axis, m: initial_m until start_s, a quintic to factor * initial_m over
    duration_s (s), then constant. factor in (0, 1] narrows; 1 keeps the width."""

    initial_m: Vec3
    factor: float = 1.0
    start_s: float = 0.0
    duration_s: float = 0.0

    def __post_init__(self):
        if not all(w > 0.0 and math.isfinite(w) for w in self.initial_m):
            raise ValueError(f"half widths must be finite and > 0, got {self.initial_m}")
        if not 0.0 < self.factor <= 1.0:
            raise ValueError(f"the narrowing factor must be in (0, 1], got {self.factor}")
        if self.factor < 1.0 and not self.duration_s > 0.0:
            raise ValueError("a narrowing needs a duration > 0 (a step in the width has no derivative)")

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """(w, w', w'') per axis at t_s: m, m/s, m/s^2."""
        if self.factor == 1.0 or t_s <= self.start_s:
            return self.initial_m, ZERO3, ZERO3
        u = (t_s - self.start_s) / self.duration_s
        least = self.least_m
        if u >= 1.0:
            return least, ZERO3, ZERO3
        s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        ds = 30.0 * u * u * (1.0 - u) * (1.0 - u) / self.duration_s
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (self.duration_s * self.duration_s)
        span = tuple(self.initial_m[i] - least[i] for i in range(3))  # >= 0
        w = tuple(least[i] + span[i] * (1.0 - s) for i in range(3))  # never below least
        dw = tuple(-span[i] * ds for i in range(3))
        ddw = tuple(-span[i] * dds for i in range(3))
        return w, dw, ddw  # type: ignore[return-value]

    def sampled(self, t_s: np.ndarray) -> np.ndarray:
        """w at each of the times t_s, shape (n, 3), m (what `at` gives, for many times at once)."""
        w0 = np.asarray(self.initial_m, dtype=float)
        if self.factor == 1.0:
            return np.broadcast_to(w0, (len(t_s), 3)).copy()
        u = np.clip((np.asarray(t_s, dtype=float) - self.start_s) / self.duration_s, 0.0, 1.0)
        s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        least = np.asarray(self.least_m)
        return least[None, :] + (w0 - least)[None, :] * (1.0 - s)[:, None]

    @property
    def least_m(self) -> Vec3:
        """The narrowest half width (the schedule is monotonic)."""
        return tuple(w * self.factor for w in self.initial_m)  # type: ignore[return-value]


@dataclass(frozen=True, slots=True)
class Walls:
    """The corridor at one instant: lower and upper walls with their rates and accelerations."""

    lower_m: Vec3
    upper_m: Vec3
    lower_rate_m_s: Vec3 = ZERO3
    upper_rate_m_s: Vec3 = ZERO3
    lower_acc_m_s2: Vec3 = ZERO3
    upper_acc_m_s2: Vec3 = ZERO3

    def bounds(self, form: BarrierForm = BarrierForm.CENTERED) -> PositionBounds:
        return PositionBounds(
            self.lower_m,
            self.upper_m,
            form,
            self.lower_rate_m_s,
            self.upper_rate_m_s,
            self.lower_acc_m_s2,
            self.upper_acc_m_s2,
        )


def _walls(c: Vec3, dc: Vec3, ddc: Vec3, width: WidthSchedule, t_s: float) -> Walls:
    w, dw, ddw = width.at(t_s)
    r = range(3)
    return Walls(
        tuple(c[i] - w[i] for i in r),  # type: ignore[arg-type]
        tuple(c[i] + w[i] for i in r),  # type: ignore[arg-type]
        tuple(dc[i] - dw[i] for i in r),  # type: ignore[arg-type]
        tuple(dc[i] + dw[i] for i in r),  # type: ignore[arg-type]
        tuple(ddc[i] - ddw[i] for i in r),  # type: ignore[arg-type]
        tuple(ddc[i] + ddw[i] for i in r),  # type: ignore[arg-type]
    )


@dataclass(frozen=True, slots=True)
class MovingBox:
    """A box whose centre moves: c0 + velocity t + amplitude sin(omega t) per axis (m, m/s, m,
    rad/s), with the half width of `width`."""

    center_m: Vec3
    width: WidthSchedule
    velocity_m_s: Vec3 = ZERO3
    amplitude_m: Vec3 = ZERO3
    omega_rad_s: float = 0.0

    def walls_at(self, t_s: float) -> Walls:
        sn, cs = math.sin(self.omega_rad_s * t_s), math.cos(self.omega_rad_s * t_s)
        w, a, v, c0 = self.omega_rad_s, self.amplitude_m, self.velocity_m_s, self.center_m
        c = tuple(c0[i] + v[i] * t_s + a[i] * sn for i in range(3))
        dc = tuple(v[i] + a[i] * w * cs for i in range(3))
        ddc = tuple(-a[i] * w * w * sn for i in range(3))
        return _walls(c, dc, ddc, self.width, t_s)  # type: ignore[arg-type]

    def bounds_at(self, t_s: float) -> PositionBounds:
        return self.walls_at(t_s).bounds()

    def walls_sampled(
        self, t_s: np.ndarray, reference_pos_m: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) at each of the times t_s, shape (n, 3), m (reference_pos_m is unused)."""
        t = np.asarray(t_s, dtype=float)[:, None]
        c = np.asarray(self.center_m) + np.asarray(self.velocity_m_s) * t
        c = c + np.asarray(self.amplitude_m) * np.sin(self.omega_rad_s * t)
        w = self.width.sampled(t_s)
        return c - w, c + w


@dataclass(frozen=True, slots=True)
class Tube:
    """Walls at the reference's position +- the half width of `width`: the reference is always
    centred (the configured reference: a runner's blend-in from the initial position is off
    centre, and the config checks it too)."""

    reference: ReferenceLike
    width: WidthSchedule

    def walls_at(self, t_s: float) -> Walls:
        r = self.reference.sample(t_s)
        return _walls(r.pos_enu_m, r.vel_enu_m_s, r.acc_enu_m_s2, self.width, t_s)

    def bounds_at(self, t_s: float) -> PositionBounds:
        return self.walls_at(t_s).bounds()

    def walls_sampled(
        self, t_s: np.ndarray, reference_pos_m: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) at each of the times t_s, shape (n, 3), m; reference_pos_m: the
        reference's positions at those times when the caller has sampled them already."""
        if reference_pos_m is None:
            reference_pos_m = np.array([self.reference.sample(float(t)).pos_enu_m for t in t_s]).reshape(-1, 3)
        w = self.width.sampled(t_s)
        return reference_pos_m - w, reference_pos_m + w


Corridor = MovingBox | Tube


def with_corridor(params: OuterParams, corridor: Corridor | None, t_s: float) -> OuterParams:
    """The outer loop's parameters with the corridor's bounds at t_s (params as they are when
    there is no corridor)."""
    if corridor is None:
        return params
    return replace(params, bounds=corridor.bounds_at(t_s))
