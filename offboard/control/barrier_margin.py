"""How close to a bound the reference may come before the sampled barrier loop loses stability.

Why a reference 5 cm inside a bound makes Methods 1 and 2 cross it (issue 9: `configs/paper.toml`
with amplitude_z_m = 1.565, z_d peaking 51 mm below the 2.2 m bound, diverges at 48.5 s while the
tracking error before it is 0.1 mm). Per axis, with H = dxi/dx frozen at the reference (see
`position`: eps1 = xi - xi_d ~ H e, alpha ~ -K1 e, eps2 ~ de/dt + K1 e), the law's error dynamics
are

    d(eps1)/dt = -K1 eps1 + H eps2,   d(eps2)/dt = -H eps1 - K2 eps2

that is, in the position error e,

    e'' = -(K1 K2 + H^2) e - (K1 + K2) e'.

The cross term -H eps1 that makes the Lyapunov function decrease adds a stiffness H^2, and H
grows like 1/D^2 at a distance D from a bound (the centered form: H = (b^2 + x^2)/(b^2 - x^2)^2
in the centred coordinate). In continuous time that only makes the loop stiffer; the outer loop,
though, samples the state every dt and holds its command (zero-order hold), and the sampled
double integrator under that PD law

    [e, e']_{k+1} = [[1 - Kp dt^2/2, dt - Kd dt^2/2], [-Kp dt, 1 - Kd dt]] [e, e']_k,
    Kp = K1 K2 + H^2, Kd = K1 + K2

is stable only while its spectral radius is below 1: with the `best` gains (K1 = 10, K2 = 15 /s in
z) at 100 Hz, beyond 85 mm from the 2.2 m bound, where H = 70 and sqrt(Kp) dt = 0.71. The run
above peaks at 51 mm (radius 1.66): the loop oscillates at its sampling limit, hits both thrust
limits and is thrown through the bound. `least_margin_m` is the distance D_s at which the radius
reaches 1 (with the identified inner loop's lag and delay in the loop when the config has them:
`closed_loop_matrices`).

The guarantee the config checks (per axis and bound, for the loop linearized about the reference
with H frozen where the reference comes nearest the bound, distance D):

1. stability: D >= D_s;
2. disturbance: for ANY acceleration disturbance with |d(t)| <= d_max
   (`limits.disturbance_bound_m_s2`: what the adaptive estimates may leave), the sampled loop's
   position error is at most d_max g_e(D), where g_e is the l1 norm of its impulse response from
   d to e (`disturbance_gains`: an exact peak-to-peak bound for the linear sampled loop, summed
   over its modes), and D - d_max g_e(D) >= D_s keeps the vehicle inside the stable region
   (`least_margin_with_disturbance_m` is the least such D). The barrier only stiffens toward the
   bound, so the excursion from D is no larger than the loop as stiff as at D allows;
3. authority: the law's command never reaches the limits, so 1 and 2 apply: the reference's
   acceleration plus d_max g_u (g_u: the same bound from d to the feedback command, >= 1) fits in
   what the tilt and thrust limits give about it (`acceleration_authority_m_s2`), at every sample.

Under 1 to 3 the bound is kept with at least D_s - (the excursion) to spare. What it is not: a
proof for the nonlinear law (H varies along the excursion; the analysis freezes it), nor for a
disturbance beyond d_max (the model's mass error is one, for Method 2, which does not estimate
it), nor for an inner loop unlike the identified first-order lag and delay. Measured
(tests/test_barrier_margin.py): at 1.05 times this margin, on each axis, symmetric and offset
bounds, the paper's trajectory and hovers through PX4 SIH's identified loop, with the paper's
disturbances tripled and d_max set to cover them, no bound is crossed; the issue's run holds at
78 mm and diverges at 51 mm against a computed 85 to 87 mm.

The law can carry a stiffer barrier (`position.barrier_cross_weight`, c >= 1, the paper's c = 1):
with V = eps1^2/2 + c (eps2^2/2 + the adaptive terms), the cross term H eps1 eps2 is cancelled by
-(H/c) eps1 instead of -H eps1, and every other step of the proof is unchanged (the adaptive
laws too: their terms in V carry the same c), so dot(V) = -K1 eps1^2 - c K2 eps2^2 + ... and the
barrier keeps x inside for any finite V, for any c. What c changes: the stiffness the cross term
adds near a bound is H^2/c, so the margin shrinks about as c^(-1/4) (85 mm -> 28 mm at c = 100
for the `best` gains), and a disturbance moves eps1 further (its ultimate bound grows like
sqrt(c)) where that costs millimetres, near the bound. Far from the bounds H ~ 1 and H^2 is small
next to K1 K2: the `best` preset's paper run has RMS 0.0619 mm at c = 1 and 0.0613 mm at c = 100.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from offboard.control.barrier import AxisBarrier
from offboard.control.thrust_attitude import ThrustLimits


def sampled_spectral_radius(h: float, k1: float, k2: float, dt_s: float, cross_weight: float = 1.0) -> float:
    """The spectral radius of the sampled, linearized error dynamics (module docstring); with the
    law's cross term weighted 1 / cross_weight the stiffness it adds is H^2 / cross_weight."""
    kp, kd = k1 * k2 + h * h / cross_weight, k1 + k2
    a11, a12 = 1.0 - 0.5 * kp * dt_s * dt_s, dt_s - 0.5 * kd * dt_s * dt_s
    a21, a22 = -kp * dt_s, 1.0 - kd * dt_s
    tr, det = a11 + a22, a11 * a22 - a12 * a21
    disc = tr * tr - 4.0 * det
    if disc >= 0.0:
        r = math.sqrt(disc)
        return max(abs(0.5 * (tr + r)), abs(0.5 * (tr - r)))
    return math.sqrt(det)  # complex pair: |lambda|^2 = det


def plant_matrices(dt_s: float, lag_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) of one axis over a period, state [e, e', a]: a follows the held command
    through the first-order lag lag_s, exactly discretised (a = the command with no lag)."""
    tau, dt = max(lag_s, 1e-9), dt_s
    q = math.exp(-dt / tau)
    phi = np.array([[1.0, dt, tau * tau * (q - 1.0) + tau * dt], [0.0, 1.0, tau * (1.0 - q)], [0.0, 0.0, q]])
    gam = np.array([dt * dt / 2 - tau * dt + tau * tau * (1.0 - q), dt - tau * (1.0 - q), 1.0 - q])
    return phi, gam


def closed_loop_matrices(
    h: float, k1: float, k2: float, dt_s: float, cross_weight: float = 1.0, lag_s: float = 0.0, delay_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(M, b) of the sampled, linearized loop of one axis with the inner loop's response in it:
    x_{k+1} = M x_k + b d_k, state [e, e', a, u(k-1) .. u(k-n)], where the acceleration a follows
    the command through delay_s (whole periods) and a first-order lag lag_s (exactly
    discretised), and d is an acceleration disturbance held over the period, acting on the
    vehicle directly (not through the lag). The command is u = -Kp e - Kd e' (Kp = K1 K2 +
    H^2 / c, Kd = K1 + K2); with no lag and no delay a is the command itself."""
    kp, kd = k1 * k2 + h * h / cross_weight, k1 + k2
    n = int(round(delay_s / dt_s))
    phi, gam = plant_matrices(dt_s, lag_s)
    m = np.zeros((3 + n, 3 + n))
    m[:3, :3] = phi
    gain = np.array([-kp, -kd, 0.0])
    if n == 0:
        m[:3, :3] += np.outer(gam, gain)
    else:
        m[:3, 3 + n - 1] = gam  # the command of n periods ago acts now
        m[3, :3] = gain  # this period's command enters the delay line
        for i in range(1, n):
            m[3 + i, 3 + i - 1] = 1.0
    b = np.zeros(3 + n)
    b[:2] = (0.5 * dt_s * dt_s, dt_s)
    return m, b


def lagged_spectral_radius(
    h: float, k1: float, k2: float, dt_s: float, cross_weight: float, lag_s: float, delay_s: float
) -> float:
    """The spectral radius of closed_loop_matrices' M (the sampled PD alone without lag or delay)."""
    if lag_s <= 0.0 and delay_s <= 0.0:
        return sampled_spectral_radius(h, k1, k2, dt_s, cross_weight)
    m, _ = closed_loop_matrices(h, k1, k2, dt_s, cross_weight, lag_s, delay_s)
    return float(max(abs(np.linalg.eigvals(m))))


@dataclass(frozen=True)
class DisturbanceGains:
    """Peak-to-peak gains of the sampled loop from an acceleration disturbance bounded by 1 m/s^2
    (any sign, any time course, held over each period): the largest position error it can cause
    (s^2, i.e. m per m/s^2) and the largest feedback command it makes the law ask for (m/s^2 per
    m/s^2; at least 1, the command that cancels it). inf when the loop is not stable. These are
    the l1 norms of the impulse responses, exact bounds for the linear sampled loop."""

    error_s2: float
    command: float


MAX_TERMS = 20_000  # periods of the impulse response summed exactly (200 s at 100 Hz)
RADIUS_TOO_CLOSE_TO_ONE = 1.0 - 1e-4  # the loop barely decays: its gains are ~1e4 times the static ones


@functools.lru_cache(maxsize=65536)  # configs are loaded again and again with the same loop
def disturbance_gains(
    h: float,
    k1: float,
    k2: float,
    dt_s: float,
    cross_weight: float = 1.0,
    lag_s: float = 0.0,
    delay_s: float = 0.0,
    predicted_s: float = 0.0,
) -> DisturbanceGains:
    """DisturbanceGains of closed_loop_matrices' loop; with predicted_s > 0 the law is evaluated
    on the state predicted over that horizon (N = predicted_s / dt whole periods) by an exact
    model that cannot see the disturbance (offboard/control/latency.py, item 4): the command is
    u_k = -K (x_k - delta_k), delta_k = sum_{j=1..N} Phi^(j-1) b d_(k-j), so an impulse of d
    reaches the error through the delay-free loop M and that finite filter; the response is
    stepped exactly over the filter's N periods and summed over M's modes after."""
    m, b = closed_loop_matrices(h, k1, k2, dt_s, cross_weight, lag_s, delay_s)
    lam, vec = np.linalg.eig(m)
    r = float(max(abs(lam)))
    if r >= RADIUS_TOO_CLOSE_TO_ONE:
        return DisturbanceGains(math.inf, math.inf)
    kp, kd = k1 * k2 + h * h / cross_weight, k1 + k2
    n_pred = int(round(predicted_s / dt_s))
    # the first periods stepped exactly (the prediction error's filter acting), then the modes
    e_head, u_head, start = [], [], b.astype(float)
    if n_pred > 0:
        phi, gam = plant_matrices(dt_s, lag_s)
        g = np.zeros(m.shape[0])  # where a command enters the state: the lag, or the delay line
        if m.shape[0] == 3:
            g[:3] = gam
        else:
            g[3] = 1.0
        gain = np.array([kp, kd, 0.0])
        x, d = b.astype(float), b[:3].astype(float)  # x_1 = b; d = Phi^(k-1) b, the error's part from the impulse
        for _ in range(n_pred):
            ku = float(gain @ d)  # K delta_k
            e_head.append(x[0])
            u_head.append(-(kp * x[0] + kd * x[1]) + ku)
            x = m @ x + g * ku
            d = phi @ d
        start = x
    # the impulse response from `start` summed over its modes, x_k = V diag(lam^k) V^-1 start, for
    # at most MAX_TERMS periods, plus a bound on the rest (|e_k| <= S r^k): exact or on the safe side
    coef = np.linalg.solve(vec, start.astype(complex))
    n_terms = MAX_TERMS if r <= 0.0 else min(MAX_TERMS, int(math.ceil(math.log(1e-12) / math.log(r))) + 2)
    powers = lam[None, :] ** np.arange(n_terms)[:, None]  # (k, modes)
    e_modes, de_modes = vec[0] * coef, vec[1] * coef
    e = (powers @ e_modes).real
    de = (powers @ de_modes).real
    tail = r**n_terms / (1.0 - r)
    err = float(np.abs(e).sum()) + float(np.abs(e_modes).sum()) * tail + float(np.abs(e_head).sum())
    cmd = float(np.abs(kp * e + kd * de).sum()) + float(np.abs(kp * e_modes + kd * de_modes).sum()) * tail
    cmd += float(np.abs(u_head).sum())
    return DisturbanceGains(err, max(cmd, 1.0))


@functools.lru_cache(maxsize=65536)
def least_margin_m(
    axis: AxisBarrier,
    k1: float,
    k2: float,
    dt_s: float,
    upper: bool,
    cross_weight: float = 1.0,
    lag_s: float = 0.0,
    delay_s: float = 0.0,
) -> float:
    """The smallest distance from the upper (or lower) bound at which the sampled loop is still
    stable (spectral radius < 1), m; 0 when it is stable all the way to the bound's neighbourhood
    that the barrier's numerics allow (1e-6 of the width)."""

    def radius_at(d: float) -> float:
        x = axis.upper - d if upper else axis.lower + d
        return lagged_spectral_radius(axis.h(x), k1, k2, dt_s, cross_weight, lag_s, delay_s)

    width = axis.upper - axis.lower
    lo, hi = 1e-6 * width, 0.5 * width  # radius_at decreases with the distance
    if radius_at(lo) < 1.0:
        return 0.0
    if radius_at(hi) >= 1.0:
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if radius_at(mid) >= 1.0:
            lo = mid
        else:
            hi = mid
    return hi


@dataclass(frozen=True)
class AxisLoop:
    """One axis's sampled loop: the law's gains K1, K2 (1/s), the outer period (s), the barrier's
    cross weight and the inner loop's lag and delay (s); predicted_s: the horizon over which the
    law predicts the state it acts on (offboard/control/latency.py; 0: the plain law)."""

    k1: float
    k2: float
    dt_s: float
    cross_weight: float = 1.0
    lag_s: float = 0.0
    delay_s: float = 0.0
    predicted_s: float = 0.0

    def stable_from_m(self, axis: AxisBarrier, upper: bool) -> float:
        return least_margin_m(axis, self.k1, self.k2, self.dt_s, upper, self.cross_weight, self.lag_s, self.delay_s)

    def gains(self, axis: AxisBarrier, upper: bool, distance_m: float) -> DisturbanceGains:
        """disturbance_gains of the loop as stiff as the barrier makes it distance_m from the bound."""
        x = axis.upper - distance_m if upper else axis.lower + distance_m
        return disturbance_gains(
            axis.h(x), self.k1, self.k2, self.dt_s, self.cross_weight, self.lag_s, self.delay_s, self.predicted_s
        )


def margin_slack_m(
    axis: AxisBarrier, loop: AxisLoop, upper: bool, disturbance_m_s2: float, distance_m: float, stable_from_m: float
) -> float:
    """distance - d_max g_e(distance) - D_s, m: >= 0 when a reference at distance_m from the bound
    keeps the vehicle in the stable region (D_s = stable_from_m, least_margin_m) under the
    disturbance bound d_max (least_margin_with_disturbance_m is the least distance where it is >= 0)."""
    return distance_m - disturbance_m_s2 * loop.gains(axis, upper, distance_m).error_s2 - stable_from_m


@functools.lru_cache(maxsize=4096)  # a campaign loads many configs with the same gains and bounds
def least_margin_with_disturbance_m(axis: AxisBarrier, loop: AxisLoop, upper: bool, disturbance_m_s2: float) -> float:
    """The least distance D from the bound at which a reference keeps the vehicle in the loop's
    stable region under any disturbance bounded by disturbance_m_s2: D - d_max g_e(D) >= D_s,
    where D_s is least_margin_m (stability) and g_e(D) the error gain (disturbance_gains) of the
    loop as stiff as it is at D (the barrier only stiffens toward the bound, so the excursion
    from D is no larger than that). inf when no distance inside half the width is enough."""
    d_s = loop.stable_from_m(axis, upper)
    if disturbance_m_s2 <= 0.0:
        return d_s
    half = 0.5 * (axis.upper - axis.lower)

    def slack(d: float) -> float:
        return margin_slack_m(axis, loop, upper, disturbance_m_s2, d, d_s)

    # slack is -inf at d_s (the loop's gain diverges there) and grows about like d beyond; take
    # the first sign change on a geometric grid, then bisect
    prev, grid = d_s, [d_s + (half - d_s) * (2.0 ** (k - 24)) for k in range(25)]  # from 2^-24 of the room
    for d in grid:
        if slack(d) >= 0.0:
            lo, hi = prev, d
            for _ in range(24):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if slack(mid) >= 0.0 else (mid, hi)
            return hi
        prev = d
    return math.inf


def acceleration_authority_m_s2(
    limits: ThrustLimits, mass_kg: float, gravity_m_s2: float, acc_z_m_s2: float
) -> tuple[float, float, float]:
    """(horizontal, up, down) acceleration the limits allow, m/s^2, about a vertical acceleration
    acc_z_m_s2 (thrust_attitude.limit_thrust_vector: the vertical part has priority, the
    horizontal part is bounded by the tilt and by what is left of the thrust magnitude)."""
    f_z = mass_kg * (gravity_m_s2 + acc_z_m_s2)
    up = limits.thrust_max_n / mass_kg - gravity_m_s2 - acc_z_m_s2
    down = gravity_m_s2 + acc_z_m_s2 - limits.thrust_min_n / mass_kg
    if f_z <= 0.0 or f_z >= limits.thrust_max_n:
        return 0.0, up, down
    horizontal = min(f_z * math.tan(limits.max_tilt_rad), math.sqrt(limits.thrust_max_n**2 - f_z**2)) / mass_kg
    return horizontal, up, down
