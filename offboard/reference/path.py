"""Paths from waypoints: a minimum-snap piecewise polynomial reference, world ENU (m, rad).

Waypoints (position ENU m, yaw) come timed (a time each) or untimed (then `allocate_times` times
them from speed, acceleration, jerk and yaw-rate limits). Each axis (x, y, z and the unwrapped yaw)
is the interpolant of least snap, the minimiser of the integral of (d^4 p / dt^4)^2 over piecewise
polynomials through the waypoints at their times, at rest at both ends (velocity, acceleration and
jerk zero at the first and last waypoint, so the hold before and after joins it with C^3).

Why it is a degree-7 spline with C^6 at the waypoints: on a segment the Euler-Lagrange equation
of the integral is d^8 p / dt^8 = 0, so p is a septic. Written in Hermite form by its position,
velocity, acceleration and jerk at both ends, it is C^3 at every waypoint by construction; the
interior knots' velocity, acceleration and jerk are the free variables. Varying them, the boundary
terms of the integration by parts, sum over j of (-1)^j [p^(4+j)] delta p^(3-j), vanish for every
free variation (delta p itself is zero: the waypoint is fixed) exactly when p^(4), p^(5) and
p^(6) are continuous too. Only p^(7) jumps at a waypoint. The law uses the reference's position,
velocity and acceleration (and the yaw's rate and acceleration), the compensated loop
(control/compensation.py) differences the acceleration for the jerk, and the body-rate
feed-forward's du/dt is that jerk: all continuous, with continuous derivatives to spare (snap,
its rate of change), so no derivative the law or the feed-forward takes ever steps.

The free variables solve a symmetric positive-definite block-tridiagonal system (the cost is a sum
over segments of a quadratic form in the segment's two end states), one 3x3 block per interior
waypoint, by block elimination in O(n); the four axes share the matrix. The cost's quadratic form
is computed once on the unit interval: with u = t / T and the end states scaled by T^k, the
segment's cost is T^-7 times the unit one.

Time allocation (untimed): each segment first gets the time a rest-to-rest trapezoidal profile
needs at the speed and acceleration limits (and the yaw-rate limit for its turn); the spline
through those times is then scaled in time by one factor k, which is exact: the least-snap spline
through the same waypoints at times k t is p(t / k), so its speed divides by k, acceleration by
k^2, jerk by k^3. k is chosen from the peaks on a sample of 64 points per segment with a 1 %
margin, and the result is checked on a sample four times finer; a limit it exceeds is an error,
never a silent excess.

At rest at every waypoint (`stop`, path.at_waypoints = "stop"): every waypoint's velocity,
acceleration and jerk are zero, so each segment is the septic smoothstep along the straight line
between its two waypoints (the least snap that stops there): no overshoot, C^3 at the waypoints;
segments are then independent and each is scaled in time by its own factor.

Pure: the standard library and numpy (numpy only to build and check; `sample` is plain floats,
as the laws call it at every step).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from offboard.control.types import ReferenceSample

MAX_WAYPOINTS = 10_000  # bounds the work of building and checking a path (a few tenths of a second)
MAX_PATH_S = 3600.0  # the longest flight (scenario.duration_s's range)
MIN_SEGMENT_S = 0.05  # an untimed segment is never shorter
MIN_TIMED_SEGMENT_S = 0.001  # nor a timed one shorter than this (a 1 kHz log is the densest file)
MAX_ABS_POSITION_M = 1000.0  # as the config's positions and bounds (scenario.initial_position_m's range)
MAX_ABS_YAW_DEG = 3600.0  # ten turns
CHECK_SAMPLES = 64  # per segment, for the peaks the time scale is chosen from
VERIFY_SAMPLES = 256  # per segment, for the check of the result
SAMPLE_BUDGET = 250_000  # at most this many instants per check (fewer per segment on long paths)
MIN_SAMPLES = 16  # per segment, whatever the budget
TIME_MARGIN = 0.01  # the scaled peaks sit this fraction below their limit
_DEGREE = 7
_N = _DEGREE + 1  # coefficients per segment and axis
_AXES = 4  # x, y, z, yaw


class PathError(ValueError):
    """A path that cannot be flown: one line naming the file, where in it, and the reason."""

    kind = "bad path"

    def __init__(self, source: str, where: str, what: str):
        super().__init__(f"{source}{' ' + where if where else ''}: {self.kind}: {what}")
        self.source, self.where, self.what = source, where, what


class PathFileError(PathError):
    kind = "unreadable path file"


class TooFewWaypoints(PathError):
    kind = "fewer than two waypoints"


class NonFiniteValue(PathError):
    kind = "non-finite value"


class NonIncreasingTimes(PathError):
    kind = "non-increasing times"


class RepeatedWaypoint(PathError):
    kind = "repeated waypoint"


class LimitsUnmet(PathError):
    kind = "limits cannot be met"


class IllConditioned(PathError):
    kind = "path cannot be computed accurately"


INTERPOLATION_TOLERANCE_M = 1e-6  # the built curve must pass this close to every waypoint
# untimed waypoints closer than this (and turning less than MIN_TURN_RAD) are one point repeated:
# the curve itself is only held to INTERPOLATION_TOLERANCE_M, and a segment of 1e-300 m is timed
# in 1e-300 s, whose powers overflow
MIN_SPACING_M = INTERPOLATION_TOLERANCE_M
MIN_TURN_RAD = 1e-6


@dataclass(frozen=True)
class Waypoints:
    """What a path file holds. `labels[i]` says where waypoint i is in `source` ("row 4");
    pos_enu_m (n, 3) m, yaw_deg (n,) deg ENU (from east, counter-clockwise), t_s (n,) s or None."""

    source: str
    labels: tuple[str, ...]
    pos_enu_m: np.ndarray
    yaw_deg: np.ndarray
    t_s: np.ndarray | None = None

    @property
    def timed(self) -> bool:
        return self.t_s is not None


@dataclass(frozen=True)
class PathLimits:
    """Limits on the smooth path (not only its waypoints); 0 for the jerk: none."""

    max_speed_m_s: float = 1.0
    max_acceleration_m_s2: float = 1.0
    max_jerk_m_s3: float = 0.0
    max_yaw_rate_rad_s: float = math.radians(45.0)


@dataclass(frozen=True)
class VehicleLimits:
    """What the controller may command (limits.* and model.*): the path's own thrust vector,
    m (a + g e3), must fit, or the law would saturate on the reference alone."""

    mass_kg: float
    gravity_m_s2: float
    max_tilt_rad: float
    thrust_min_n: float
    thrust_max_n: float


# ---- validation ------------------------------------------------------------------------------


def validate(w: Waypoints) -> None:
    """Raise the named PathError of the first problem of `w`: the count, then each row's values
    (finite, in range), then the times (or, untimed, repeated waypoints)."""
    n = len(w.labels)
    if n < 2:
        raise TooFewWaypoints(w.source, "", f"{n} waypoint{'' if n == 1 else 's'}; a path needs at least two")
    if n > MAX_WAYPOINTS:
        raise PathFileError(w.source, "", f"{n} waypoints, more than the {MAX_WAYPOINTS} a path may have")
    _check_values(w)
    if w.t_s is not None:
        _check_times(w, w.t_s)
        return
    yaw = unwrapped_yaw_rad(w.yaw_deg)
    for i in range(1, n):
        apart_m = float(np.max(np.abs(w.pos_enu_m[i] - w.pos_enu_m[i - 1])))  # on the axis that moves most
        turn_rad = abs(float(yaw[i] - yaw[i - 1]))
        if apart_m == 0.0 and turn_rad == 0.0:
            raise RepeatedWaypoint(
                w.source,
                w.labels[i],
                f"the same as {w.labels[i - 1]}: an untimed path cannot time a segment of zero length",
            )
        if apart_m < MIN_SPACING_M and turn_rad < MIN_TURN_RAD:
            raise RepeatedWaypoint(
                w.source,
                w.labels[i],
                f"{apart_m:.3g} m from {w.labels[i - 1]} (and {turn_rad:.3g} rad of yaw): within "
                f"{1e6 * MIN_SPACING_M:g} um on every axis and {1e6 * MIN_TURN_RAD:g} urad, the same point to an "
                "untimed path, which cannot time a segment of no length",
            )


def _check_values(w: Waypoints) -> None:
    """Every value finite, positions within MAX_ABS_POSITION_M and yaws within MAX_ABS_YAW_DEG."""
    p = w.pos_enu_m
    cols = [("x", p[:, 0], MAX_ABS_POSITION_M, "m"), ("y", p[:, 1], MAX_ABS_POSITION_M, "m")]
    cols += [("z", p[:, 2], MAX_ABS_POSITION_M, "m"), ("yaw", w.yaw_deg, MAX_ABS_YAW_DEG, "deg")]
    if w.t_s is not None:
        cols.insert(0, ("t", w.t_s, MAX_PATH_S, "s"))
    for i in range(len(w.labels)):
        for name, col, most, unit in cols:
            if not math.isfinite(col[i]):
                raise NonFiniteValue(w.source, w.labels[i], f"{name} = {col[i]}")
            if name != "t" and abs(col[i]) > most:
                raise PathFileError(w.source, w.labels[i], f"{name} = {col[i]:g} {unit} is beyond +-{most:g} {unit}")


def _check_times(w: Waypoints, t: np.ndarray) -> None:
    """Times from 0 s, increasing by at least MIN_TIMED_SEGMENT_S, within the longest flight."""
    if t[0] < 0.0:
        raise NonIncreasingTimes(w.source, w.labels[0], f"t = {t[0]:g} s is before the flight's start (0 s)")
    for i in range(1, len(t)):
        if not t[i] > t[i - 1]:
            raise NonIncreasingTimes(
                w.source, w.labels[i], f"t = {t[i]:g} s does not follow t = {t[i - 1]:g} s ({w.labels[i - 1]})"
            )
        if t[i] - t[i - 1] < MIN_TIMED_SEGMENT_S:
            raise NonIncreasingTimes(
                w.source,
                w.labels[i],
                f"t = {t[i]:g} s is less than {1e3 * MIN_TIMED_SEGMENT_S:g} ms after t = {t[i - 1]:g} s "
                f"({w.labels[i - 1]})",
            )
    if t[-1] > MAX_PATH_S:
        raise LimitsUnmet(w.source, w.labels[-1], f"t = {t[-1]:g} s is beyond the longest flight, {MAX_PATH_S:g} s")


def unwrapped_yaw_rad(yaw_deg: np.ndarray) -> np.ndarray:
    """The yaw column in rad without its wraps (consecutive waypoints turn the short way, at most
    180 deg), shifted by whole turns so that the first lies in [-pi, pi) (the blend into the path
    and the vehicle's heading are wrapped angles)."""
    yaw = np.unwrap(np.radians(np.asarray(yaw_deg, dtype=float)))
    turns = math.floor((yaw[0] + math.pi) / (2.0 * math.pi))
    return yaw - 2.0 * math.pi * turns


# ---- the least-snap spline -------------------------------------------------------------------


def _unit_cost() -> tuple[np.ndarray, np.ndarray]:
    """(Q, B): the integral over u in [0, 1] of (d^4 q / du^4)^2 is d' Q d for the septic q with
    end states d = (q, q', q'', q''') at u = 0 then at u = 1; its monomial coefficients are B d."""
    a = np.zeros((_N, _N))
    for k in range(4):
        for m in range(k, _N):
            a[k, m] = math.factorial(k) if m == k else 0.0
            a[4 + k, m] = math.factorial(m) // math.factorial(m - k)
    basis = np.linalg.inv(a)  # monomial coefficients of each end state's basis function
    h = np.zeros((_N, _N))
    for m in range(4, _N):
        for n in range(4, _N):
            fm, fn = math.factorial(m) / math.factorial(m - 4), math.factorial(n) / math.factorial(n - 4)
            h[m, n] = fm * fn / (m + n - 7)
    return basis.T @ h @ basis, basis


_UNIT_COST, _UNIT_BASIS = _unit_cost()


def _state_scale(duration_s: float) -> np.ndarray:
    """S: the unit interval's end states from the segment's, (p, T v, T^2 a, T^3 j) at each end."""
    s = np.array([1.0, duration_s, duration_s**2, duration_s**3])
    return np.concatenate([s, s])


def _segment_cost(duration_s: float) -> np.ndarray:
    s = _state_scale(duration_s)
    return duration_s**-7 * (s[:, None] * _UNIT_COST * s[None, :])


def _free_states(times_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(n, 4, D) the position, velocity, acceleration and jerk at each waypoint of the least-snap
    spline through values (n, D) at times_s (n,), at rest at both ends (module docstring)."""
    n = len(times_s)
    states = np.zeros((n, 4, values.shape[1]))
    states[:, 0, :] = values
    if n == 2:
        return states
    costs = [_segment_cost(float(d)) for d in np.diff(times_s)]
    m = n - 2  # interior waypoints, unknowns (v, a, j) each
    diag, lower, rhs = np.zeros((m, 3, 3)), np.zeros((m, 3, 3)), np.zeros((m, 3, values.shape[1]))
    for k in range(m):
        before, after = costs[k], costs[k + 1]  # the segments ending and starting at waypoint k + 1
        diag[k] = before[5:8, 5:8] + after[1:4, 1:4]
        if k:
            lower[k] = before[5:8, 1:4]
        rhs[k] = -(
            np.outer(before[5:8, 0], values[k])
            + np.outer(before[5:8, 4] + after[1:4, 0], values[k + 1])
            + np.outer(after[1:4, 4], values[k + 2])
        )
    # symmetric diagonal scaling (the unknowns' units differ by powers of the durations), then
    # block elimination of the positive-definite system
    scale = np.array([1.0 / np.sqrt(np.diag(d)) for d in diag])
    diag = scale[:, :, None] * diag * scale[:, None, :]
    lower[1:] = scale[1:, :, None] * lower[1:] * scale[:-1, None, :]
    rhs = scale[:, :, None] * rhs
    for k in range(1, m):
        w = np.linalg.solve(diag[k - 1].T, lower[k].T).T  # lower[k] inv(diag[k - 1])
        diag[k] = diag[k] - w @ lower[k].T
        rhs[k] = rhs[k] - w @ rhs[k - 1]
    x = np.zeros_like(rhs)
    x[-1] = np.linalg.solve(diag[-1], rhs[-1])
    for k in range(m - 2, -1, -1):
        x[k] = np.linalg.solve(diag[k], rhs[k] - lower[k + 1].T @ x[k + 1])
    states[1:-1, 1:, :] = scale[:, :, None] * x
    return states


def _coefficients(times_s: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(N, 8, D) each segment's polynomial coefficients in s = t - t_i (ascending powers)."""
    out = np.zeros((len(times_s) - 1, _N, states.shape[2]))
    powers = np.arange(_N)
    for i, duration in enumerate(np.diff(times_s)):
        d = np.concatenate([states[i], states[i + 1]]) * _state_scale(float(duration))[:, None]
        out[i] = (_UNIT_BASIS @ d) / float(duration) ** powers[:, None]
    return out


def _derivative(coeffs: np.ndarray, order: int) -> np.ndarray:
    """The coefficients (ascending) of the order-th derivative, same shape (zeros at the top)."""
    out = np.zeros_like(coeffs)
    for m in range(order, _N):
        out[:, m - order] = coeffs[:, m] * (math.factorial(m) / math.factorial(m - order))
    return out


def spline(times_s: np.ndarray, values: np.ndarray, stop: bool = False) -> np.ndarray:
    """(N, 8, D) the least-snap spline's coefficients through values (n, D) at times_s (n,);
    stop: at rest at every waypoint (velocity, acceleration, jerk zero: each segment the septic
    smoothstep along the straight line between its waypoints, the least snap that stops there)."""
    if stop:
        states = np.zeros((len(times_s), 4, values.shape[1]))
        states[:, 0, :] = values
        return _coefficients(times_s, states)
    return _coefficients(times_s, _free_states(times_s, values))


def _horner(c: tuple[float, ...], s: float) -> float:
    r = 0.0
    for x in c:
        r = r * s + x
    return r


def _axis_polys(coeffs: np.ndarray) -> tuple:
    """Per segment, per axis: the (position, velocity, acceleration, jerk) polynomials in s,
    highest power first for Horner's rule, as plain floats so that `sample` needs no numpy."""
    derivs = np.stack([coeffs] + [_derivative(coeffs, k) for k in (1, 2, 3)])  # (order, N, 8, axis)
    nested = np.transpose(derivs[:, :, ::-1, :], (1, 3, 0, 2)).tolist()  # (N, axis, order, 8)
    return tuple(tuple(tuple(tuple(c) for c in axis) for axis in seg) for seg in nested)


def _velocity_roots(coeffs: np.ndarray, durations_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(segment index, u in [0, 1]) of the real parts of every root of each segment's velocity
    on each axis (coeffs (N, 8, D) ascending in s): eigenvalues of the companion matrices of the
    velocity in u = s / T, all at once; a velocity of lower degree goes through np.roots."""
    n, _, d = coeffs.shape
    powers = durations_s[:, None] ** np.arange(_N - 1)[None, :]  # (N, 7)
    vel = np.arange(1, _N)[None, :, None] * coeffs[:, 1:, :] * powers[:, :, None]  # (N, 7, D), in u
    vel = np.moveaxis(vel, 2, 1).reshape(n * d, _N - 1)  # row = (segment, axis)
    lead = vel[:, -1]
    full = np.abs(lead) > 1e-12 * np.abs(vel).max(axis=1).clip(min=1e-300)
    segs, us = [], []
    if full.any():
        monic = vel[full, :-1] / lead[full, None]
        comp = np.zeros((len(monic), _N - 2, _N - 2))
        comp[:, 1:, :-1] = np.eye(_N - 3)
        comp[:, :, -1] = -monic
        roots = np.linalg.eigvals(comp).real
        segs.append(np.repeat(np.nonzero(full)[0] // d, _N - 2))
        us.append(roots.reshape(-1))
    for row in np.nonzero(~full)[0]:
        if np.any(vel[row]):
            r = np.roots(np.trim_zeros(vel[row], "b")[::-1]).real
            segs.append(np.full(len(r), row // d))
            us.append(r)
    if not segs:
        return np.zeros(0, dtype=int), np.zeros(0)
    seg, u = np.concatenate(segs), np.concatenate(us)
    keep = (u >= 0.0) & (u <= 1.0)
    return seg[keep], u[keep]


# ---- the reference ---------------------------------------------------------------------------


@dataclass(frozen=True)
class PathReference:
    """The smooth reference through a file's waypoints: `sample(t_s)` as every Reference, the
    first waypoint held before its time and the last after its own (at rest: the spline ends with
    zero velocity, acceleration and jerk). Built by `build`."""

    source: str
    labels: tuple[str, ...]
    knots_s: tuple[float, ...]  # the waypoints' times
    waypoints: tuple[tuple[float, float, float, float], ...]  # x, y, z ENU m, yaw rad (unwrapped)
    stops: bool  # at rest at every waypoint (straight lines between)
    timed: bool  # the file's times (else allocated from the limits)
    # derived from the above (so not compared): per segment, axis and derivative order the Horner
    # coefficients in s, for `sample`; and (N, 8, 4) ascending, for the vectorised checks
    polys: tuple = field(compare=False, repr=False)
    coeffs: np.ndarray = field(compare=False, repr=False)

    @property
    def start_s(self) -> float:
        return self.knots_s[0]

    @property
    def end_s(self) -> float:
        return self.knots_s[-1]

    def _at(self, t_s: float, order: int) -> tuple[float, float, float, float] | None:
        """The order-th derivative of (x, y, z, yaw) at t_s; None outside the path (held)."""
        if not self.knots_s[0] < t_s < self.knots_s[-1]:
            return None
        i = bisect.bisect_right(self.knots_s, t_s) - 1
        s = t_s - self.knots_s[i]
        seg = self.polys[i]
        return (
            _horner(seg[0][order], s),
            _horner(seg[1][order], s),
            _horner(seg[2][order], s),
            _horner(seg[3][order], s),
        )

    def sample(self, t_s: float) -> ReferenceSample:
        if not self.knots_s[0] < t_s < self.knots_s[-1]:
            w = self.waypoints[0] if t_s <= self.knots_s[0] else self.waypoints[-1]
            return ReferenceSample((w[0], w[1], w[2]), yaw_enu_rad=w[3])
        i = bisect.bisect_right(self.knots_s, t_s) - 1
        s = t_s - self.knots_s[i]
        px, py, pz, pyaw = self.polys[i]
        return ReferenceSample(
            (_horner(px[0], s), _horner(py[0], s), _horner(pz[0], s)),
            (_horner(px[1], s), _horner(py[1], s), _horner(pz[1], s)),
            (_horner(px[2], s), _horner(py[2], s), _horner(pz[2], s)),
            _horner(pyaw[0], s),
            _horner(pyaw[1], s),
            _horner(pyaw[2], s),
        )

    def jerk(self, t_s: float) -> tuple[float, float, float, float]:
        """d^3/dt^3 of (x, y, z, yaw), m/s^3 and rad/s^3 (zero in the holds)."""
        return self._at(t_s, 3) or (0.0, 0.0, 0.0, 0.0)

    def segment_of(self, t_s: float) -> int:
        """The segment holding t_s (0 to N - 1; the holds count as the first and last)."""
        return min(max(bisect.bisect_right(self.knots_s, t_s) - 1, 0), len(self.knots_s) - 2)

    def where(self, t_s: float) -> str:
        """Where t_s falls in the file, for messages: 'between row 3 and row 4, t = 5.20 s'."""
        if t_s <= self.knots_s[0]:
            return f"at {self.labels[0]}, t = {t_s:.2f} s"
        if t_s >= self.knots_s[-1]:
            return f"at {self.labels[-1]}, t = {t_s:.2f} s"
        i = self.segment_of(t_s)
        return f"between {self.labels[i]} and {self.labels[i + 1]}, t = {t_s:.2f} s"

    def grid(self, order: int, per_segment: int = VERIFY_SAMPLES) -> tuple[np.ndarray, np.ndarray]:
        """(t (M,), values (M, 4)): the order-th derivative of (x, y, z, yaw) at per_segment + 1
        evenly spaced instants of each segment, ends included (vectorised, for the checks)."""
        knots = np.asarray(self.knots_s)
        durations = np.diff(knots)
        u = np.linspace(0.0, 1.0, per_segment + 1)
        s = durations[:, None] * u[None, :]  # (N, K)
        c = _derivative(self.coeffs, order) if order else self.coeffs
        values = np.broadcast_to(c[:, None, _N - 1, :], (*s.shape, _AXES))
        for j in range(_N - 2, -1, -1):  # Horner's rule, (N, K, 4)
            values = values * s[:, :, None] + c[:, None, j, :]
        t = knots[:-1, None] + s
        return t.reshape(-1), values.reshape(-1, _AXES)

    def positions(self, t_s: np.ndarray) -> np.ndarray:
        """(M, 4) x, y, z, yaw at the instants t_s (M,), vectorised; held outside the path."""
        knots = np.asarray(self.knots_s)
        seg = np.clip(np.searchsorted(knots, t_s, side="right") - 1, 0, len(knots) - 2)
        s = np.clip(t_s - knots[seg], 0.0, knots[seg + 1] - knots[seg])
        c = self.coeffs[seg]  # (M, 8, 4)
        out = c[:, _N - 1, :]
        for j in range(_N - 2, -1, -1):
            out = out * s[:, None] + c[:, j, :]
        return out

    def position_extent(self, t0_s: float, t1_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(min, max) of the position over [t0_s, t1_s], exactly: at the interval's ends, the
        waypoints and every root of each segment's velocity (the polynomial's overshoot between
        waypoints included). An extra candidate is harmless (it is a point of the path), so every
        root's real part is tried."""
        knots = np.asarray(self.knots_s)
        durations = np.diff(knots)
        seg, u = _velocity_roots(self.coeffs[:, :, :3], durations)
        t = np.concatenate([[t0_s, t1_s], knots, knots[seg] + u * durations[seg]])
        t = t[(t >= t0_s) & (t <= t1_s)]
        p = self.positions(t)[:, :3]
        lo, hi = p.min(axis=0), p.max(axis=0)
        return tuple(float(x) for x in lo), tuple(float(x) for x in hi)

    def time_of_extreme(self, axis: int, upper: bool, t1_s: float) -> float:
        """When the position on `axis` reaches its max (upper) or min over [0, t1_s] (sampled, for
        the message that names where)."""
        t, pos = self.grid(0, 64)
        inside = (t >= 0.0) & (t <= t1_s)
        if not inside.any():
            return 0.0
        values = pos[inside, axis]
        k = int(np.argmax(values) if upper else np.argmin(values))
        return float(t[inside][k])


# ---- building, timing and checking -----------------------------------------------------------


def _reference(w: Waypoints, times_s: np.ndarray, values: np.ndarray, stop: bool = False) -> PathReference:
    coeffs = spline(times_s, values, stop)
    return PathReference(
        w.source,
        w.labels,
        tuple(float(t) for t in times_s),
        tuple((float(r[0]), float(r[1]), float(r[2]), float(r[3])) for r in values),
        stop,
        w.timed,
        _axis_polys(coeffs),
        coeffs,
    )


def _rest_to_rest_s(distance_m: float, speed_m_s: float, accel_m_s2: float) -> float:
    """The shortest rest-to-rest time over distance_m at the speed and acceleration limits (a
    trapezoidal speed profile, triangular when the distance is too short to reach the speed)."""
    if distance_m >= speed_m_s**2 / accel_m_s2:
        return distance_m / speed_m_s + speed_m_s / accel_m_s2
    return 2.0 * math.sqrt(distance_m / accel_m_s2)


@dataclass(frozen=True)
class Peaks:
    """The largest |v|, |a|, |j| (3-D norms, m/s, m/s^2, m/s^3) and |yaw rate| (rad/s) of a path
    on a sample, with when each occurs."""

    speed_m_s: tuple[float, float]  # (value, t_s)
    acceleration_m_s2: tuple[float, float]
    jerk_m_s3: tuple[float, float]
    yaw_rate_rad_s: tuple[float, float]


def samples_per_segment(segments: int, most: int, budget: int = SAMPLE_BUDGET) -> int:
    """`most` per segment, fewer on a long path (at most `budget` in all), never below MIN_SAMPLES."""
    return max(MIN_SAMPLES, min(most, budget // max(segments, 1)))


def peaks(ref: PathReference, per_segment: int | None = None) -> Peaks:
    """On VERIFY_SAMPLES per segment (within SAMPLE_BUDGET) unless told."""
    if per_segment is None:
        per_segment = samples_per_segment(len(ref.knots_s) - 1, VERIFY_SAMPLES)
    out = []
    for order in (1, 2, 3):
        t, d = ref.grid(order, per_segment)
        norm = np.linalg.norm(d[:, :3], axis=1)
        k = int(np.argmax(norm))
        out.append((float(norm[k]), float(t[k])))
        if order == 1:
            yaw_rate = np.abs(d[:, 3])
            j = int(np.argmax(yaw_rate))
            yaw = (float(yaw_rate[j]), float(t[j]))
    return Peaks(out[0], out[1], out[2], yaw)


def _ratios(p: Peaks, limits: PathLimits) -> list[tuple[float, str, tuple[float, float], float, str]]:
    """(the time scale this limit needs, name, peak, limit, unit) per limit that is set."""
    out = [
        (p.speed_m_s[0] / limits.max_speed_m_s, "speed", p.speed_m_s, limits.max_speed_m_s, "m/s"),
        (
            math.sqrt(p.acceleration_m_s2[0] / limits.max_acceleration_m_s2),
            "acceleration",
            p.acceleration_m_s2,
            limits.max_acceleration_m_s2,
            "m/s^2",
        ),
        (
            p.yaw_rate_rad_s[0] / limits.max_yaw_rate_rad_s,
            "yaw rate",
            p.yaw_rate_rad_s,
            limits.max_yaw_rate_rad_s,
            "rad/s",
        ),
    ]
    if limits.max_jerk_m_s3 > 0.0:
        out.append(
            (math.cbrt(p.jerk_m_s3[0] / limits.max_jerk_m_s3), "jerk", p.jerk_m_s3, limits.max_jerk_m_s3, "m/s^3")
        )
    return out


_LIMIT_KEYS = {
    "speed": "path.max_speed_m_s",
    "acceleration": "path.max_acceleration_m_s2",
    "jerk": "path.max_jerk_m_s3",
    "yaw rate": "path.max_yaw_rate_deg_s",
}


def _segment_scales(ref: PathReference, limits: PathLimits, per_segment: int) -> np.ndarray:
    """(N,) per segment, the time scale its own peaks need to meet every limit that is set."""
    n = len(ref.knots_s) - 1
    need = np.zeros(n)
    for order, exponent in ((1, 1.0), (2, 0.5), (3, 1.0 / 3.0)):
        limit = {1: limits.max_speed_m_s, 2: limits.max_acceleration_m_s2, 3: limits.max_jerk_m_s3}[order]
        _, d = ref.grid(order, per_segment)
        d = d.reshape(n, per_segment + 1, _AXES)
        if limit > 0.0:
            need = np.maximum(need, (np.linalg.norm(d[:, :, :3], axis=2).max(axis=1) / limit) ** exponent)
        if order == 1:
            need = np.maximum(need, np.abs(d[:, :, 3]).max(axis=1) / limits.max_yaw_rate_rad_s)
    return need


def allocate_times(w: Waypoints, values: np.ndarray, limits: PathLimits, stop: bool = False) -> np.ndarray:
    """The waypoints' times (from 0) for an untimed path: rest-to-rest per segment, then scaled
    in time so that the tightest limit is met with TIME_MARGIN (module docstring): by one factor
    for the whole spline, or with stop (segments independent) by each segment's own."""
    dist = np.linalg.norm(np.diff(values[:, :3], axis=0), axis=1)
    turn = np.abs(np.diff(values[:, 3]))
    seg = np.array(
        [
            max(
                _rest_to_rest_s(float(d), limits.max_speed_m_s, limits.max_acceleration_m_s2),
                float(a) / limits.max_yaw_rate_rad_s,
                MIN_SEGMENT_S,
            )
            for d, a in zip(dist, turn)
        ]
    )
    first = _reference(w, np.concatenate([[0.0], np.cumsum(seg)]), values, stop)
    scales = _segment_scales(first, limits, samples_per_segment(len(seg), CHECK_SAMPLES, SAMPLE_BUDGET // 4))
    # never shorter than a timed segment may be: a tiny segment's own scale (stop) or a path whose
    # limits are far from binding can be ~0 s, whose powers overflow; the checks see the result
    seg = np.maximum(seg * (scales if stop else scales.max()) * (1.0 + TIME_MARGIN), MIN_TIMED_SEGMENT_S)
    times = np.concatenate([[0.0], np.cumsum(seg)])
    if times[-1] > MAX_PATH_S:
        raise LimitsUnmet(
            w.source,
            "",
            f"at these limits the path would last {times[-1]:.0f} s, beyond the longest flight ({MAX_PATH_S:g} s)",
        )
    return times


def check_limits(ref: PathReference, limits: PathLimits) -> None:
    """LimitsUnmet when the smooth path (on VERIFY_SAMPLES per segment) exceeds a limit."""
    for ratio, name, (value, t), limit, unit in _ratios(peaks(ref), limits):
        if ratio > 1.0:
            if name == "yaw rate":
                value, limit, unit = math.degrees(value), math.degrees(limit), "deg/s"
            raise LimitsUnmet(
                ref.source,
                ref.where(t),
                f"the path's {name} reaches {value:.3g} {unit}, above {_LIMIT_KEYS[name]} = {limit:.3g} {unit}",
            )


def check_vehicle(ref: PathReference, v: VehicleLimits) -> None:
    """LimitsUnmet when the path's own thrust vector m (a + g e3) needs more tilt or thrust than
    the controller may command (limits.max_tilt_deg, thrust_min_n, thrust_max_n)."""
    t, acc = ref.grid(2, samples_per_segment(len(ref.knots_s) - 1, VERIFY_SAMPLES))
    f = v.mass_kg * acc[:, :3]
    f[:, 2] += v.mass_kg * v.gravity_m_s2
    thrust = np.linalg.norm(f, axis=1)
    tilt = np.arctan2(np.hypot(f[:, 0], f[:, 1]), f[:, 2])
    checks = (
        (tilt, v.max_tilt_rad, "tilt", "limits.max_tilt_deg", math.degrees, "deg", True),
        (thrust, v.thrust_max_n, "thrust", "limits.thrust_max_n", float, "N", True),
        (thrust, v.thrust_min_n, "thrust", "limits.thrust_min_n", float, "N", False),
    )
    for values, limit, name, key, show, unit, upper in checks:
        k = int(np.argmax(values) if upper else np.argmin(values))
        if (values[k] > limit) if upper else (values[k] < limit):
            raise LimitsUnmet(
                ref.source,
                ref.where(float(t[k])),
                f"flying the path alone needs a {name} of {show(values[k]):.3g} {unit}, "
                f"{'above' if upper else 'below'} {key} ({show(limit):.3g} {unit})",
            )


def build(w: Waypoints, limits: PathLimits, vehicle: VehicleLimits | None = None, stop: bool = False) -> PathReference:
    """The smooth reference through `w` (timed: at its times; untimed: timed by `allocate_times`;
    stop: at rest at each waypoint), its limits checked on the result; a named PathError
    otherwise."""
    validate(w)
    values = np.column_stack([np.asarray(w.pos_enu_m, dtype=float), unwrapped_yaw_rad(w.yaw_deg)])
    try:
        with np.errstate(over="raise", divide="raise", invalid="raise"):
            times = np.asarray(w.t_s, dtype=float) if w.t_s is not None else allocate_times(w, values, limits, stop)
            ref = _reference(w, times, values, stop)
        if not np.all(np.isfinite(ref.coeffs)):
            raise FloatingPointError("non-finite coefficients")
    except (ArithmeticError, np.linalg.LinAlgError) as exc:  # a geometry the validation let through
        raise IllConditioned(w.source, "", f"the spline cannot be computed ({type(exc).__name__}: {exc})") from None
    check_limits(ref, limits)
    if vehicle is not None:
        check_vehicle(ref, vehicle)
    _check_accuracy(ref, values)
    return ref


def _check_accuracy(ref: PathReference, values: np.ndarray) -> None:
    """IllConditioned when rounding has moved the curve off a waypoint (times so uneven that a
    long segment's polynomial cancels huge terms; limits that hold make it impossible in practice)."""
    knots = np.asarray(ref.knots_s)
    for side in (np.nextafter(knots, -np.inf), knots):
        off = np.abs(ref.positions(side) - values)
        i = int(np.argmax(off.max(axis=1)))
        if off[i].max() > INTERPOLATION_TOLERANCE_M:
            raise IllConditioned(
                ref.source,
                ref.labels[i],
                f"the curve passes {off[i].max():.3g} m (or rad) from the waypoint (segment times too uneven: "
                "add waypoints in the long segments)",
            )
