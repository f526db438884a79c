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
limits and is thrown through the bound. `least_margin_m` is the distance at which the radius
reaches 1; the config refuses a reference that comes closer. It is a linearization with the
command neither limited nor delayed: measured, the same run holds at 78 mm and diverges at 51 mm,
and at 1.05 times the margin it holds with the paper's disturbances tripled
(tests/test_barrier_margin.py), so the margin is on the safe side of what was measured there; it
is not a proof under tilt and thrust limits or any disturbance (issue 9's first item asks for
that).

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

import math

import numpy as np

from offboard.control.barrier import AxisBarrier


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


def lagged_spectral_radius(
    h: float, k1: float, k2: float, dt_s: float, cross_weight: float, lag_s: float, delay_s: float
) -> float:
    """The same sampled loop with the inner loop's response in it: the acceleration follows the
    command through delay_s (whole periods) and a first-order lag lag_s (the attitude loop, for
    the horizontal axes), exactly discretised: state [e, e', a, u(k-1) .. u(k-n)]."""
    if lag_s <= 0.0 and delay_s <= 0.0:
        return sampled_spectral_radius(h, k1, k2, dt_s, cross_weight)
    kp, kd = k1 * k2 + h * h / cross_weight, k1 + k2
    n = int(round(delay_s / dt_s))
    tau, dt = max(lag_s, 1e-9), dt_s
    q = math.exp(-dt / tau)
    phi = np.array([[1.0, dt, tau * tau * (q - 1.0) + tau * dt], [0.0, 1.0, tau * (1.0 - q)], [0.0, 0.0, q]])
    gam = np.array([dt * dt / 2 - tau * dt + tau * tau * (1.0 - q), dt - tau * (1.0 - q), 1.0 - q])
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
    return float(max(abs(np.linalg.eigvals(m))))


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
