"""Identification of an autopilot's inner loop from what we sent and what it did (pure: numpy, no I/O).

What is identified
------------------
Per attitude axis (roll, pitch, yaw; ZYX Euler angles of the body FRD frame relative to LOCAL_NED,
commanded: SET_ATTITUDE_TARGET.q, measured: the attitude the autopilot reports), the response of
the autopilot's attitude loop seen from the offboard computer, modelled as a pure delay `d` and a
unit-DC linear lag `G(s)`, with a free gain `K` and offset `c`:

    y(t) = K * (G * u)(t - d) + c,   G(s) = 1 / (tau s + 1)                      (first order)
                                     G(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2)     (second order)

`u` is the commanded angle held between setpoints (the autopilot keeps the last one: a zero-order
hold); `y` the measured angle. `d` covers everything between our `send` and our reception of the
response: link latency both ways, the autopilot's scheduling and its estimator's delay, so it is the
delay an outer loop running on this computer actually sees. `K` should come out near 1 (a
well-tuned loop tracks its setpoint); `c` absorbs trim and estimator offsets.

The thrust channel is the same model with input u = thrust_norm * cos(roll) cos(pitch) (the vertical
part of the thrust, tilt measured) and output the vertical acceleration a_up (m/s^2, from the
differentiated vertical velocity): in hover-trimmed flight a_up = K (u - T_hover) after the lag,
so the gain is the thrust curve's local slope (m/s^2 per unit thrust) and the hover thrust is
T_hover = -c / K, the thrust at which the vehicle neither climbs nor sinks. T_hover is well
determined even when the thrust hardly varies (it is then the mean thrust); K needs thrust
variation, which `excitation` reports.

How it is fitted (output error, grid over the nonlinear parameters)
-------------------------------------------------------------------
1. The input is sampled as a zero-order hold on a uniform grid of step h (5 ms) and the unit-DC
   model simulated on it for a batch of candidate lags at once, with the exact ZOH discretisation
   x[k+1] = Ad x[k] + Bd u[k], Ad = exp(A h), Bd = A^-1 (Ad - I) B (first order: Ad = exp(-h/tau),
   Bd = 1 - Ad), starting at rest at the first input.
2. A delay only shifts an LTI system's output, so one simulation serves every delay: the model's
   output at a measurement time t_i is the simulated output at t_i - d (linear interpolation on the
   grid: the simulated output is smooth, so sub-step delays are resolved).
3. For each (delay, lag) candidate, K and c enter linearly: ordinary least squares on the
   measurement samples gives them in closed form and the residual sum of squares
   RSS = Syy - Sxy^2 / Sxx (centred sums). This is the output-error criterion, which unlike an
   equation-error (ARX) fit is not biased by noise on the measured output.
4. Search: a coarse grid (delay 0..max in 10 ms, lags log-spaced; scored on every 4th sample),
   then local grids around the best candidate, each finer, down to 0.2 ms in delay and ~0.6 % in
   the lag, the finest repeated while the optimum still moves.
5. What the data fix: at the low frequencies a figure-eight excites, delay and lag trade off (a
   shorter delay with a slower lag fits almost as well), so `equivalent_delay_s` (delay + tau, or
   delay + 2 zeta / wn: the low-frequency phase delay) is better determined than either part.
6. Goodness: variance accounted for, VAF = 1 - RSS / Syy (1 = perfect, 0 = no better than the
   mean). The second-order model always fits at least as well, so it is chosen only when it
   removes at least `SECOND_ORDER_GAIN` (10 %) of the first-order model's residual and at least
   `SECOND_ORDER_MIN_VAF_GAIN` (0.1 %) of the whole variance: on the recorded flights both orders
   explain 99.8 to 99.99 % and the second gains at most 0.02 %, a split of the same lag between
   delay and dynamics that the data cannot make (see 5), so the simpler model is kept.

Limits. An axis whose commanded angle hardly moves (`MIN_ATTITUDE_EXCITATION_RAD`, 0.5 deg std;
`MIN_THRUST_EXCITATION` for the thrust; e.g. the yaw of a figure-eight flown at a constant heading)
cannot be identified: its fit is returned but flagged `identified = False`, as is a fit that
explains less than `MIN_VAF` or whose delay sits on the search's bound. A recorded flight is
closed loop: our outer loop reacts to the estimate, so the command is correlated with the
estimator's corrections; the output-error fit is consistent for noise on the measurement alone,
not for disturbances fed back through the controller, which is why the thrust slope needs
deliberate thrust steps. The same functions take the time series of a live excitation flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from offboard.conversions import frames

GRID_STEP_S = 0.005
MAX_DELAY_S = 0.30
REFINE_REPEATS = 6
COARSE_SUBSAMPLE = 4  # the coarse grid is scored on every 4th sample
SECOND_ORDER_GAIN = 0.10  # fraction of the first-order residual a second order must remove
SECOND_ORDER_MIN_VAF_GAIN = 0.001  # ... and of the whole variance
MIN_VAF = 0.5  # below this the model explains too little to be used
AXES = ("roll", "pitch", "yaw")


class Order(int, Enum):
    FIRST = 1
    SECOND = 2


@dataclass(frozen=True)
class LagModel:
    """Delay + unit-DC lag + gain + offset: y = K (G u)(t - d) + c."""

    order: Order
    delay_s: float
    gain: float
    offset: float
    time_constant_s: float = math.nan  # first order
    natural_frequency_rad_s: float = math.nan  # second order
    damping: float = math.nan  # second order
    regressor_gain: float = 0.0  # y also has regressor_gain * z (the thrust channel: -drag / mass, 1/s)

    @property
    def equivalent_delay_s(self) -> float:
        """Delay plus the lag's low-frequency phase delay (tau, or 2 zeta / wn): the quantity the
        data fix best, since a short delay with a slower lag fits almost as well as the reverse."""
        lag = self.time_constant_s if self.order is Order.FIRST else 2.0 * self.damping / self.natural_frequency_rad_s
        return self.delay_s + lag

    @property
    def lag_params(self) -> tuple[float, ...]:
        if self.order is Order.FIRST:
            return (self.time_constant_s,)
        return (self.natural_frequency_rad_s, self.damping)


@dataclass(frozen=True)
class ChannelFit:
    """The chosen model of one channel, its goodness and the alternative order's."""

    model: LagModel
    vaf: float
    vaf_first: float
    vaf_second: float
    excitation: float  # standard deviation of the input over the fitted samples (input units)
    n_samples: int
    identified: bool
    reason: str = ""


# ---- simulation ---------------------------------------------------------------------------------


def _expm_batch(M: np.ndarray) -> np.ndarray:
    """exp of a batch of small matrices (P, n, n): Taylor series with scaling and squaring."""
    norm = np.max(np.sum(np.abs(M), axis=2), axis=1)
    s = np.maximum(0, np.ceil(np.log2(np.maximum(norm, 1e-300) / 0.5))).astype(int)
    smax = int(s.max()) if s.size else 0
    A = M / (2.0**s)[:, None, None]
    n = M.shape[1]
    E = np.broadcast_to(np.eye(n), M.shape).copy()
    term = E.copy()
    for k in range(1, 14):
        term = term @ A / k
        E = E + term
    for j in range(smax):
        sq = s > j
        E[sq] = E[sq] @ E[sq]
    return E


def _discretise_second(wn: np.ndarray, zeta: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad (P,2,2), Bd (P,2)) of wn^2/(s^2 + 2 zeta wn s + wn^2), state [y, dy/dt], ZOH of step h."""
    P = wn.size
    M = np.zeros((P, 3, 3))
    M[:, 0, 1] = 1.0
    M[:, 1, 0] = -(wn**2)
    M[:, 1, 1] = -2.0 * zeta * wn
    M[:, 1, 2] = wn**2
    E = _expm_batch(M * h)
    return E[:, :2, :2], E[:, :2, 2]


def simulate_batch(order: Order, lag: np.ndarray, u_grid: np.ndarray, h: float) -> np.ndarray:
    """Unit-DC responses (N, P) to the ZOH input u_grid (N,), for P lag parameter rows of `lag`
    ((P,) time constants, or (P, 2) natural frequencies and dampings), starting at rest at u[0]."""
    n = u_grid.size
    if order is Order.FIRST:
        a = np.exp(-h / np.asarray(lag, dtype=float).reshape(-1))
        b = 1.0 - a
        y = np.empty((n, a.size))
        x = np.full(a.size, u_grid[0])
        for k in range(n):
            y[k] = x
            x = a * x + b * u_grid[k]
        return y
    lag2 = np.asarray(lag, dtype=float).reshape(-1, 2)
    Ad, Bd = _discretise_second(lag2[:, 0], lag2[:, 1], h)
    a00, a01, a10, a11 = Ad[:, 0, 0], Ad[:, 0, 1], Ad[:, 1, 0], Ad[:, 1, 1]
    b0, b1 = Bd[:, 0], Bd[:, 1]
    y = np.empty((n, lag2.shape[0]))
    x0 = np.full(lag2.shape[0], u_grid[0])
    x1 = np.zeros(lag2.shape[0])
    for k in range(n):
        y[k] = x0
        uk = u_grid[k]
        x0, x1 = a00 * x0 + a01 * x1 + b0 * uk, a10 * x0 + a11 * x1 + b1 * uk
    return y


def zoh(t_events_s: np.ndarray, values: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """The value last set at or before each time of t_s (the first value before the first event)."""
    i = np.searchsorted(t_events_s, t_s, side="right") - 1
    return values[np.clip(i, 0, len(values) - 1)]


def predict(model: LagModel, t_in_s: np.ndarray, u: np.ndarray, t_out_s: np.ndarray) -> np.ndarray:
    """The model's output at t_out_s for the input events (t_in_s, u)."""
    t0 = min(t_in_s[0], t_out_s[0] - model.delay_s)
    grid = np.arange(t0, t_out_s[-1] + 2 * GRID_STEP_S, GRID_STEP_S)
    y0 = simulate_batch(model.order, np.array([model.lag_params]), zoh(t_in_s, u, grid), GRID_STEP_S)
    return model.gain * _shifted(y0, t0, GRID_STEP_S, t_out_s - model.delay_s)[:, 0] + model.offset


def _shifted(y0: np.ndarray, t0: float, h: float, t_s: np.ndarray) -> np.ndarray:
    """y0 (N, P) on the grid t0 + k h, linearly interpolated at times t_s (M,): (M, P)."""
    pos = (t_s - t0) / h
    i = np.clip(np.floor(pos).astype(int), 0, y0.shape[0] - 2)
    f = (pos - i)[:, None]
    return y0[i] * (1.0 - f) + y0[i + 1] * f


# ---- the fit ------------------------------------------------------------------------------------


@dataclass
class _Problem:
    t0: float
    u_grid: np.ndarray
    t_out: np.ndarray  # measurement times of the fitted samples
    yc: np.ndarray  # centred measurements (without their part explained by zc, when there is one)
    y_mean: float
    syy: float  # of yc
    zc: np.ndarray | None = None  # a centred extra regressor at the samples (the thrust's velocity)
    z_mean: float = 0.0
    zy: float = 0.0  # zc . (the centred measurements)


def _problem(t0: float, u_grid: np.ndarray, t_out: np.ndarray, y: np.ndarray, z: np.ndarray | None) -> _Problem:
    """The fit's sums; with an extra regressor z, y is taken with its least-squares part in z
    removed (Frisch-Waugh: then the lag's gain is fitted on what z does not explain)."""
    yc = y - y.mean()
    if z is None:
        return _Problem(t0, u_grid, t_out, yc, float(y.mean()), float(yc @ yc))
    zc = z - z.mean()
    szz = float(zc @ zc)
    zy = float(zc @ yc)
    if szz > 0:
        yc = yc - zc * (zy / szz)
    return _Problem(t0, u_grid, t_out, yc, float(y.mean()), float(yc @ yc), zc, float(z.mean()), zy)


def _subsampled(prob: _Problem, step: int) -> _Problem:
    """Every step-th sample (the coarse grid only needs to find the right neighbourhood)."""
    y = (prob.yc + prob.y_mean)[::step]
    if prob.zc is not None:  # back to the measurements (yc had zc's part removed)
        szz = float(prob.zc @ prob.zc)
        y = y + (prob.zc * (prob.zy / szz if szz > 0 else 0.0))[::step]
        return _problem(prob.t0, prob.u_grid, prob.t_out[::step], y, (prob.zc + prob.z_mean)[::step])
    return _problem(prob.t0, prob.u_grid, prob.t_out[::step], y, None)


def _rss(prob: _Problem, y0: np.ndarray, delays: np.ndarray):
    """For each delay (D,) and simulated lag row (P): RSS (D, P), gain (D, P), offset (D, P), and
    the extra regressor's coefficient (D, P; 0 without one)."""
    D, P = delays.size, y0.shape[1]
    rss, gain, off, zgain = np.empty((D, P)), np.empty((D, P)), np.empty((D, P)), np.zeros((D, P))
    zc = prob.zc
    szz = float(zc @ zc) if zc is not None else 0.0
    for j, d in enumerate(delays):
        x = _shifted(y0, prob.t0, GRID_STEP_S, prob.t_out - d)
        xm = x.mean(axis=0)
        xc = x - xm
        zx = zc @ xc if zc is not None and szz > 0 else np.zeros(P)
        if zc is not None and szz > 0:
            xc = xc - np.outer(zc, zx / szz)
        sxx = np.einsum("mp,mp->p", xc, xc)
        sxy = prob.yc @ xc
        k = np.where(sxx > 0, sxy / np.where(sxx > 0, sxx, 1.0), 0.0)
        rss[j] = prob.syy - k * sxy
        gain[j] = k
        if szz > 0:
            zgain[j] = (prob.zy - k * zx) / szz
        off[j] = prob.y_mean - k * xm - zgain[j] * prob.z_mean
    return rss, gain, off, zgain


def _search(prob: _Problem, order: Order, lags: np.ndarray, delays: np.ndarray):
    """(rss, delay, lag row, gain, offset, extra regressor's coefficient) of the best grid point."""
    y0 = simulate_batch(order, lags, prob.u_grid, GRID_STEP_S)
    rss, gain, off, zgain = _rss(prob, y0, delays)
    j, p = np.unravel_index(int(np.argmin(rss)), rss.shape)
    return (
        float(rss[j, p]),
        float(delays[j]),
        np.atleast_1d(lags[p]),
        float(gain[j, p]),
        float(off[j, p]),
        float(zgain[j, p]),
    )


def _delay_grid(center: float, half: float, step: float, max_delay_s: float) -> np.ndarray:
    return np.clip(np.arange(center - half, center + half + step / 2, step), 0.0, max_delay_s)


def _local_lags(order: Order, best: np.ndarray, ratio: float) -> np.ndarray:
    if order is Order.FIRST:
        return best[0] * np.geomspace(1 / ratio, ratio, 11)
    wn = best[0] * np.geomspace(1 / ratio, ratio, 9)
    zeta = np.clip(best[1] * np.geomspace(1 / ratio, ratio, 9), 0.05, 5.0)
    return np.array([(w, z) for w in wn for z in zeta])


def _coarse_lags(order: Order) -> np.ndarray:
    if order is Order.FIRST:
        return np.geomspace(0.005, 3.0, 56)
    return np.array([(w, z) for w in np.geomspace(1.0, 120.0, 30) for z in np.linspace(0.2, 2.0, 13)])


def _fit_order(prob: _Problem, order: Order, max_delay_s: float) -> tuple[float, LagModel]:
    """(rss, model): coarse grid, then two finer local grids."""
    coarse = _subsampled(prob, COARSE_SUBSAMPLE)
    best = _search(coarse, order, _coarse_lags(order), np.arange(0.0, max_delay_s + 1e-9, 0.010))
    best = (math.inf, *best[1:])  # its RSS is over fewer samples
    # local grids, finer each round; the last is repeated while it still moves (delay and lag
    # trade off against each other, so the optimum can lie along a diagonal of the grid)
    rounds = ((0.012, 0.002, 1.15), (0.0024, 0.0002, 1.03)) + ((0.0024, 0.0002, 1.03),) * REFINE_REPEATS
    for half, step, ratio in rounds:
        cand = _search(prob, order, _local_lags(order, best[2], ratio), _delay_grid(best[1], half, step, max_delay_s))
        moved = cand[0] < best[0] * (1.0 - 1e-6)
        if cand[0] <= best[0]:
            best = cand
        if not moved and step < 0.001:
            break
    rss, delay, lag, gain, off, zgain = best
    if order is Order.FIRST:
        return rss, LagModel(order, delay, gain, off, time_constant_s=float(lag[0]), regressor_gain=zgain)
    return rss, LagModel(
        order, delay, gain, off, natural_frequency_rad_s=float(lag[0]), damping=float(lag[1]), regressor_gain=zgain
    )


def fit_channel(
    t_in_s: np.ndarray,
    u: np.ndarray,
    t_out_s: np.ndarray,
    y: np.ndarray,
    window_s: tuple[float, float] | None = None,
    max_delay_s: float = MAX_DELAY_S,
    min_excitation: float = 0.0,
    regressor: np.ndarray | None = None,
) -> ChannelFit:
    """Fit y(t) = K (G u)(t - d) + c (module docstring) to input events (t_in_s, u) and output
    samples (t_out_s, y), using the output samples inside window_s (default: all those at least
    max_delay_s after the first input); with `regressor` (values at t_out_s), y = K (G u)(t - d)
    + b z + c, b in the model's regressor_gain. Raises ValueError on too little data."""
    t_in_s, u, t_out_s, y = (np.asarray(a, dtype=float) for a in (t_in_s, u, t_out_s, y))
    if t_in_s.size < 10 or t_out_s.size < 10:
        raise ValueError("too few samples to fit")
    lo = t_in_s[0] + max_delay_s + 2 * GRID_STEP_S
    hi = t_out_s[-1]
    if window_s is not None:
        lo, hi = max(lo, window_s[0]), min(hi, window_s[1])
    keep = (t_out_s >= lo) & (t_out_s <= hi) & np.isfinite(y)
    if regressor is not None:
        regressor = np.asarray(regressor, dtype=float)
        keep &= np.isfinite(regressor)
    if keep.sum() < 20:
        raise ValueError(f"too few output samples in the window [{lo:.2f}, {hi:.2f}] s")
    t0 = t_in_s[0]
    grid = np.arange(t0, hi + 2 * GRID_STEP_S, GRID_STEP_S)
    u_grid = zoh(t_in_s, u, grid)
    y_k = y[keep]
    prob = _problem(t0, u_grid, t_out_s[keep], y_k, None if regressor is None else regressor[keep])
    syy = float(np.sum((y_k - y_k.mean()) ** 2))  # the goodness is of the whole variance
    if syy <= 0.0:
        raise ValueError("the output does not vary: nothing to fit")
    in_window = (grid >= lo) & (grid <= hi)
    excitation = float(np.std(u_grid[in_window]))
    rss1, m1 = _fit_order(prob, Order.FIRST, max_delay_s)
    rss2, m2 = _fit_order(prob, Order.SECOND, max_delay_s)
    vaf1, vaf2 = 1.0 - rss1 / syy, 1.0 - rss2 / syy
    second = rss2 <= (1.0 - SECOND_ORDER_GAIN) * rss1 and vaf2 - vaf1 >= SECOND_ORDER_MIN_VAF_GAIN
    chosen, vaf = (m2, vaf2) if second else (m1, vaf1)
    reason = ""
    if excitation < min_excitation:
        reason = f"input hardly varies (std {excitation:.3g} < {min_excitation:.3g}, input units)"
    elif vaf < MIN_VAF:
        reason = f"the model explains only {100 * vaf:.0f} % of the variance"
    elif chosen.delay_s >= max_delay_s - 1e-9:
        reason = f"the delay sits on the search's bound ({max_delay_s:g} s)"
    return ChannelFit(chosen, vaf, vaf1, vaf2, excitation, int(keep.sum()), not reason, reason)


# ---- the inner loop -----------------------------------------------------------------------------

MIN_ATTITUDE_EXCITATION_RAD = math.radians(0.5)
MIN_THRUST_EXCITATION = 0.005
ACCEL_SMOOTHING_S = 0.05


@dataclass(frozen=True)
class InnerLoopFit:
    axes: dict[str, ChannelFit]  # roll, pitch, yaw
    thrust: ChannelFit  # input thrust_norm * cos(tilt), output a_up m/s^2

    @property
    def hover_thrust_norm(self) -> float:
        m = self.thrust.model
        return -m.offset / m.gain if m.gain != 0 else math.nan

    @property
    def vertical_drag_1_s(self) -> float:
        """Vertical drag per unit mass fitted with the thrust (1/s; 0 when not fitted)."""
        return -self.thrust.model.regressor_gain


def euler_series(q_wxyz: np.ndarray) -> np.ndarray:
    """(N, 3) ZYX roll, pitch, yaw (rad, yaw unwrapped) of (N, 4) quaternions [w, x, y, z] of body
    FRD relative to LOCAL_NED."""
    out = np.array([frames.euler_zyx_from_matrix(frames.matrix_from_quat_wxyz(tuple(q))) for q in q_wxyz])
    out[:, 2] = np.unwrap(out[:, 2])
    return out


def vertical_acceleration(t_s: np.ndarray, vz_ned_m_s: np.ndarray, smoothing_s: float = ACCEL_SMOOTHING_S):
    """(t, a_up m/s^2): central differences of the NED vertical velocity, averaged over
    `smoothing_s` on both sides (the differentiated estimate is noisy)."""
    t_s, v_up = np.asarray(t_s, float), -np.asarray(vz_ned_m_s, float)
    a = np.gradient(v_up, t_s)
    n = max(1, int(round(smoothing_s / max(np.median(np.diff(t_s)), 1e-6))))
    kernel = np.ones(2 * n + 1) / (2 * n + 1)
    a_s = np.convolve(a, kernel, mode="same")
    return t_s[n:-n], a_s[n:-n]


def fit_inner_loop(
    t_cmd_s: np.ndarray,
    q_cmd_wxyz: np.ndarray,
    thrust_norm: np.ndarray,
    t_att_s: np.ndarray,
    q_att_wxyz: np.ndarray,
    t_vel_s: np.ndarray,
    vz_ned_m_s: np.ndarray,
    window_s: tuple[float, float] | None = None,
    channel_windows_s: dict[str, tuple[float, float]] | None = None,
    vertical_drag: bool = False,
) -> InnerLoopFit:
    """Fit roll, pitch, yaw and the thrust channel from the commands (SET_ATTITUDE_TARGET: times,
    q LOCAL_NED -> body FRD, normalized thrust), the reported attitude and the NED vertical velocity,
    all on one clock (s). channel_windows_s: a window per channel ("roll", "pitch", "yaw",
    "thrust") in place of window_s, for a flight that excites one channel at a time (the
    excitation of `offboard identify --connect`: each channel is fitted where it was excited, so
    that the yaw steps identify yaw and the thrust steps the thrust slope). vertical_drag: the
    thrust channel's output also has a term in the vertical velocity, a_up = K (G u) - (D / m) v_up
    + c (the airframe's drag: a thrust step makes the vehicle climb, and the drag on that climb,
    unmodelled, biases the slope: 13.7 instead of 17.0 m/s^2 in the loopback test's flight; with
    the term, 16.8), the fitted D / m in InnerLoopFit.vertical_drag_1_s."""
    windows = channel_windows_s or {}
    cmd = euler_series(np.asarray(q_cmd_wxyz, float))
    att = euler_series(np.asarray(q_att_wxyz, float))
    # the commanded yaw's unwrapping must start on the same branch as the measured one
    cmd[:, 2] += 2 * math.pi * np.round((att[0, 2] - cmd[0, 2]) / (2 * math.pi))
    axes = {
        name: fit_channel(
            t_cmd_s,
            cmd[:, i],
            t_att_s,
            att[:, i],
            windows.get(name, window_s),
            min_excitation=MIN_ATTITUDE_EXCITATION_RAD,
        )
        for i, name in enumerate(AXES)
    }
    tilt_cos = np.cos(att[:, 0]) * np.cos(att[:, 1])
    u_thrust = np.asarray(thrust_norm, float) * np.interp(t_cmd_s, t_att_s, tilt_cos)
    t_a, a_up = vertical_acceleration(t_vel_s, vz_ned_m_s)
    v_up = -np.interp(t_a, np.asarray(t_vel_s, float), np.asarray(vz_ned_m_s, float)) if vertical_drag else None
    thrust = fit_channel(
        t_cmd_s,
        u_thrust,
        t_a,
        a_up,
        windows.get("thrust", window_s),
        min_excitation=MIN_THRUST_EXCITATION,
        regressor=v_up,
    )
    return InnerLoopFit(axes, thrust)
