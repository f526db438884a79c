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

Moving bounds (a corridor, `offboard.control.corridor`): an axis may carry the bounds' rates
l', u' (m/s) and accelerations l'', u'' (m/s^2) at the instant it describes. Only the centered form
is derived for them (the paper's form would need 0 inside the bounds at every instant; the config
refuses it). With dl = x - l and du = u - x the centered transform is a difference of two walls,

    xi = (1/du - 1/dl) / 2,     H = d xi/dx = (1/du^2 + 1/dl^2) / 2,

so xi depends on x and t through the distances to the walls alone, and

    d xi/dt = H x' + P,                 P = (d xi/dl) l' + (d xi/du) u' = -(l'/dl^2 + u'/du^2) / 2
    dH/dt   = (x' - u')/du^3 - (x' - l')/dl^3        (= dh_dx x' for fixed bounds)
    dP/dt   = (x' - l') l'/dl^3 - l''/(2 dl^2) + (u' - x') u'/du^3 - u''/(2 du^2)

(`partial_t`, `h_rate`, `partial_t_rate`): the mixed partials d2 xi/dx dl = 1/dl^3, d2 xi/dx du =
-1/du^3, d2 xi/dl2 = -1/dl^3, d2 xi/du2 = 1/du^3, d2 xi/dl du = 0, collected along the motion.
None of them needs the vehicle's acceleration. For fixed bounds P = dP/dt = 0 and every formula
is the fixed one; `position` keeps the fixed law's own arithmetic for a static axis.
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
    lower_rate: float = 0.0  # l', m/s (a moving corridor; 0 for fixed bounds)
    upper_rate: float = 0.0  # u', m/s
    lower_acc: float = 0.0  # l'', m/s^2
    upper_acc: float = 0.0  # u'', m/s^2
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
        motion = (self.lower_rate, self.upper_rate, self.lower_acc, self.upper_acc)
        if not all(math.isfinite(m) for m in motion):
            raise ValueError(f"the bounds' rates and accelerations must be finite, got {motion}")
        if self.form is BarrierForm.PAPER and any(m != 0.0 for m in motion):
            raise ValueError("moving bounds are derived for the centered barrier form only, not the paper's")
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

    @property
    def moving(self) -> bool:
        """Whether the bounds move at this instant (any rate or acceleration non-zero)."""
        return self.lower_rate != 0.0 or self.upper_rate != 0.0 or self.lower_acc != 0.0 or self.upper_acc != 0.0

    def partial_t(self, x: float) -> float:
        """P = d xi/dt at fixed x (1/(m s)): the bounds' motion through d xi/dl l' + d xi/du u'."""
        self.check(x)
        dl, du = x - self.lower, self.upper - x
        return -0.5 * (self.lower_rate / (dl * dl) + self.upper_rate / (du * du))

    def h_rate(self, x: float, v: float) -> float:
        """dH/dt (1/(m^2 s)) along x(t) with velocity v (m/s) while the bounds move."""
        self.check(x)
        dl, du = x - self.lower, self.upper - x
        return (v - self.upper_rate) / (du * du * du) - (v - self.lower_rate) / (dl * dl * dl)

    def partial_t_rate(self, x: float, v: float) -> float:
        """dP/dt (1/(m s^2)) along x(t) with velocity v (m/s): P's partials in x, l, u times x',
        l', u' plus d xi/dl l'' + d xi/du u''."""
        self.check(x)
        dl, du = x - self.lower, self.upper - x
        lr, ur = self.lower_rate, self.upper_rate
        return (
            (v - lr) * lr / (dl * dl * dl)
            - 0.5 * self.lower_acc / (dl * dl)
            + (ur - v) * ur / (du * du * du)
            - 0.5 * self.upper_acc / (du * du)
        )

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
    # a moving corridor's walls at this instant: their rates (m/s) and accelerations (m/s^2)
    lower_rate_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    upper_rate_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lower_acc_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    upper_acc_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _axes: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        lr, ur, la, ua = self.lower_rate_m_s, self.upper_rate_m_s, self.lower_acc_m_s2, self.upper_acc_m_s2
        axes = tuple(
            AxisBarrier(self.lower_m[i], self.upper_m[i], self.form, i, lr[i], ur[i], la[i], ua[i]) for i in range(3)
        )
        object.__setattr__(self, "_axes", axes)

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
