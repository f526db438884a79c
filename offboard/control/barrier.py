"""Barrier transform of position bounds (the paper's state-constraint transformation).

For one axis with bounds lower < upper, the paper maps the constrained coordinate x onto an
unconstrained one,

    paper form:     xi = x / ((x - lower)(upper - x))
    centered form:  xi = (x - c) / ((x - lower)(upper - x)),   c = (lower + upper) / 2,

which goes to -inf / +inf at the bounds, so a bounded xi keeps x strictly inside. Its derivative is
`H = d xi / d x`, so that `d xi / dt = H(x) dx/dt`.

Errata (docs/paper.md lists all six):

1. The paper prints `h = (upper + lower - 2x) / D^2` with D = (x - lower)(upper - x). That is
   the derivative of 1/D, not of x/D; it vanishes at x = 0, where the vehicle starts, so H^-1 is
   singular there. The derivative of the paper's xi is `(x^2 - lower*upper) / D^2`.
2. The paper's xi is monotonic on (lower, upper) only when lower < 0 < upper (the numerator
   x^2 - lower*upper must stay positive). The centered form has `H = (w^2 + u^2) / D^2 > 0` for
   any bounds (u = x - c, w the half width) and equals the paper's for symmetric bounds. The
   centered form is the default; the paper's form is refused for bounds that do not contain 0.

A state at or beyond a bound raises `OutOfBoundsError`; the transform never returns inf or NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum


class BarrierForm(str, Enum):
    PAPER = "paper"
    CENTERED = "centered"


class OutOfBoundsError(ValueError):
    """A coordinate at or beyond a bound, where the barrier transform is not defined."""

    def __init__(self, axis: int, value: float, lower: float, upper: float):
        self.axis, self.value, self.lower, self.upper = axis, value, lower, upper
        super().__init__(
            f"axis {'xyz'[axis] if 0 <= axis < 3 else axis}: {value!r} m is outside the open "
            f"interval ({lower}, {upper}) m"
        )


@dataclass(frozen=True, slots=True)
class AxisBarrier:
    """The transform of one axis. `lower`, `upper` in m (world ENU), lower < upper."""

    lower: float
    upper: float
    form: BarrierForm = BarrierForm.CENTERED
    axis: int = 0
    center: float = field(init=False, repr=False, compare=False)  # of xi's numerator, m
    half_width: float = field(init=False, repr=False, compare=False)  # m

    def __post_init__(self):
        if not (math.isfinite(self.lower) and math.isfinite(self.upper)):
            raise ValueError(f"bounds must be finite, got ({self.lower}, {self.upper})")
        if not self.lower < self.upper:
            raise ValueError(f"lower bound {self.lower} must be below upper bound {self.upper}")
        if self.form is BarrierForm.PAPER and not self.lower < 0.0 < self.upper:
            raise ValueError(
                f"the paper's barrier x/((x-L)(U-x)) is not monotonic on ({self.lower}, "
                f"{self.upper}) because the interval does not contain 0; use the centered form"
            )
        # derived once: the laws evaluate the transform several times per control cycle
        object.__setattr__(self, "center", 0.0 if self.form is BarrierForm.PAPER else 0.5 * (self.lower + self.upper))
        object.__setattr__(self, "half_width", 0.5 * (self.upper - self.lower))

    def check(self, x: float) -> None:
        if not self.lower < x < self.upper:  # also rejects NaN
            raise OutOfBoundsError(self.axis, x, self.lower, self.upper)

    def xi(self, x: float) -> float:
        """The transformed coordinate (1/m)."""
        self.check(x)
        return (x - self.center) / ((x - self.lower) * (self.upper - x))

    def h(self, x: float) -> float:
        """H = d xi / d x (1/m^2), > 0 on the open interval."""
        self.check(x)
        lo, up = self.lower, self.upper
        d = (x - lo) * (up - x)
        if self.form is BarrierForm.PAPER:
            return (x * x - lo * up) / (d * d)
        w = self.half_width
        u = x - self.center
        return (w * w + u * u) / (d * d)

    def dh_dx(self, x: float) -> float:
        """d H / d x (1/m^3), used for dH/dt = dh_dx(x) * dx/dt."""
        self.check(x)
        lo, up = self.lower, self.upper
        d = (x - lo) * (up - x)
        if self.form is BarrierForm.PAPER:
            n = x * x - lo * up
            dd = up + lo - 2.0 * x
            return (2.0 * x * d - 2.0 * n * dd) / (d * d * d)
        w = self.half_width
        u = x - self.center
        return 2.0 * u * (3.0 * w * w + u * u) / (d * d * d)

    def dh_dt(self, x: float, v: float) -> float:
        """d H / d t (1/(m^2 s)) for velocity v in m/s."""
        return self.dh_dx(x) * v

    def inverse(self, xi: float) -> float:
        """The coordinate x in (lower, upper) whose transform is xi."""
        if not math.isfinite(xi):
            raise ValueError(f"xi must be finite, got {xi}")
        lo, up = self.lower, self.upper
        if self.form is BarrierForm.CENTERED:
            w = self.half_width
            # xi (w^2 - u^2) = u  ->  u = 2 xi w^2 / (1 + sqrt(1 + 4 xi^2 w^2)), the stable root
            u = 2.0 * xi * w * w / (1.0 + math.sqrt(1.0 + 4.0 * xi * xi * w * w))
            x = self.center + u
        else:
            # xi x^2 + (1 - xi (L + U)) x + xi L U = 0, the root inside (L, U)
            if xi == 0.0:
                return 0.0
            b = 1.0 - xi * (lo + up)
            disc = math.sqrt(b * b - 4.0 * xi * xi * lo * up)
            q = -0.5 * (b + math.copysign(disc, b))
            roots = (q / xi, xi * lo * up / q)
            x = min(roots, key=lambda r: 0.0 if lo < r < up else min(abs(r - lo), abs(r - up)) + 1.0)
        # rounding can land a hair outside for |xi| huge; keep the result strictly inside
        return min(max(x, math.nextafter(lo, up)), math.nextafter(up, lo))


@dataclass(frozen=True, slots=True)
class PositionBounds:
    """Axis-aligned position bounds in world ENU, metres: lower[i] < upper[i]."""

    lower_m: tuple[float, float, float]
    upper_m: tuple[float, float, float]
    form: BarrierForm = BarrierForm.CENTERED
    _axes: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(
            self, "_axes", tuple(AxisBarrier(self.lower_m[i], self.upper_m[i], self.form, i) for i in range(3))
        )

    def axes(self) -> tuple[AxisBarrier, AxisBarrier, AxisBarrier]:
        """The three axis transforms (validated at construction)."""
        return self._axes

    def contains(self, pos_m) -> bool:
        return all(self.lower_m[i] < pos_m[i] < self.upper_m[i] for i in range(3))

    def violation_m(self, pos_m) -> float:
        """How far outside the closed box pos_m is (0 inside), in m."""
        worst = 0.0
        for i in range(3):
            worst = max(worst, self.lower_m[i] - pos_m[i], pos_m[i] - self.upper_m[i])
        return worst
