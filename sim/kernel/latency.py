"""The latency-aware outer loop (offboard.control.latency.LatencyAwareOuterLoop with
compensation.AutopilotModel and _integrate_axis), operation for operation, for the in-process
link: commands are recorded once per outer tick in `cmds` (row 0 the model's steady hover at
-inf, row 1 + k the command sent at tick k), the deque of the reference being the window
[head, count) of it; `st` holds the rest of the loop's state (the ST_* slots).

In-process samples never arrive out of order (sim.link_impairment: the sample index only grows),
so the reference's branch for a sample older than the newest is never taken here; a sample as
old as the newest (none arrived) is the newest again, as in the reference."""

from __future__ import annotations

import math

from sim.kernel.jit import kernel
from sim.kernel.layout import (
    END_NONE,
    END_OUT_OF_BOUNDS,
    LAT_DELAY,
    LAT_HOVER,
    LAT_LONGEST_DELAY,
    LAT_MAX_SUBSTEP,
    LAT_OBSERVER_T,
    LAT_SETPOINT_DELAY,
    LAT_TAU,
    LO,
    METHOD,
    METHOD_ADAPTIVE,
    METHOD_PD,
    MODEL_DRAG,
    MODEL_G,
    MODEL_MASS,
    UP,
)
from sim.kernel.outer import outer_step
from sim.kernel.pymath import py_max, py_min
from sim.kernel.trajectory import sample

# st: the model's time and thrust acceleration (3); the newest sample used: its time, position,
# velocity, the model's acceleration then; the observer's b (3) and s_hat; the window of cmds
ST_T, ST_A = 0, 1
ST_ANCHOR_T, ST_ANCHOR_X, ST_ANCHOR_A = 4, 5, 11
ST_B, ST_S_HAT = 14, 17
ST_HEAD, ST_COUNT, ST_STARTED = 18, 19, 20
ST_SIZE = 21
ANCHOR_HISTORY_S = 0.5  # offboard.control.latency.ANCHOR_HISTORY_S (one anchor suffices in-process)
THRUST_SCALE_MIN_ACCEL_M_S2 = 2.5  # offboard.control.latency
THRUST_SCALE_LO, THRUST_SCALE_HI = 0.25, 4.0
INSIDE_SHARE = 1e-3  # offboard.control.compensation._INSIDE_SHARE


@kernel
def _command_at(p, cmds, st, axis: int, t_s: float) -> float:
    """AutopilotModel.command_at over the window (its times increase: the newest at or before s)."""
    s = t_s - p[LAT_DELAY + axis]
    head, count = int(st[ST_HEAD]), int(st[ST_COUNT])
    j = count - 1
    while j > head and cmds[j, 0] > s:
        j -= 1
    return cmds[j, 1 + axis]


@kernel
def _integrate_axis(x0: float, x1: float, x2: float, u: float, tau: float, c: float, bias: float, span: float,
                    max_step: float):  # fmt: skip
    """compensation._integrate_axis."""
    if span <= 0.0:
        return x0, x1, x2
    n = max(1, math.ceil(span / max_step))
    h = span / n
    p, v, a = x0, x1, x2
    if tau <= 0.0:
        a = u
    for _ in range(n):
        k10, k11 = v, a - c * v + bias
        k12 = 0.0 if tau <= 0.0 else (u - a) / tau
        v2, a2 = v + 0.5 * h * k11, a + 0.5 * h * k12  # (the stages' positions move nothing)
        k20, k21 = v2, a2 - c * v2 + bias
        k22 = 0.0 if tau <= 0.0 else (u - a2) / tau
        v3, a3 = v + 0.5 * h * k21, a + 0.5 * h * k22
        k30, k31 = v3, a3 - c * v3 + bias
        k32 = 0.0 if tau <= 0.0 else (u - a3) / tau
        v4, a4 = v + h * k31, a + h * k32
        k40, k41 = v4, a4 - c * v4 + bias
        k42 = 0.0 if tau <= 0.0 else (u - a4) / tau
        p += h * (k10 + 2 * k20 + 2 * k30 + k40) / 6.0
        v += h * (k11 + 2 * k21 + 2 * k31 + k41) / 6.0
        a += h * (k12 + 2 * k22 + 2 * k32 + k42) / 6.0
    return p, v, a


@kernel
def _first_breakpoint(p, cmds, st, axis: int, t0: float) -> int:
    """The first row of the window whose action time (send time + delay) is after t0 (the
    breakpoints of AutopilotModel.breakpoints are those rows' action times before t1)."""
    d = p[LAT_DELAY + axis]
    head, count = int(st[ST_HEAD]), int(st[ST_COUNT])
    j = count
    while j > head and t0 < cmds[j - 1, 0] + d:
        j -= 1
    return j


@kernel
def _advance(p, cmds, st, t_s: float) -> None:
    """AutopilotModel.advance (with _CommandReplay's command at each segment's middle)."""
    if t_s <= st[ST_T]:
        return
    count = int(st[ST_COUNT])
    for i in range(3):
        tau, d = p[LAT_TAU + i], p[LAT_DELAY + i]
        a = st[ST_A + i]
        s0 = st[ST_T]
        j = _first_breakpoint(p, cmds, st, i, s0)
        while True:
            last = not (j < count and cmds[j, 0] + d < t_s)
            s1 = t_s if last else cmds[j, 0] + d
            u = _command_at(p, cmds, st, i, 0.5 * (s0 + s1))
            a = u if tau <= 0.0 else u + (a - u) * math.exp(-(s1 - s0) / tau)
            if last:
                break
            s0 = s1
            j += 1
        st[ST_A + i] = a
    st[ST_T] = t_s


@kernel
def _predict(p, cmds, st, pos, vel, bias, horizon: float, out) -> None:
    """AutopilotModel.predict from (pos, vel) at the model's time over `horizon` on every axis
    into out (position 3, velocity 3, thrust acceleration 3)."""
    count = int(st[ST_COUNT])
    t0 = st[ST_T]
    t1 = t0 + horizon
    for i in range(3):
        c = p[MODEL_DRAG + i] / p[MODEL_MASS]
        g = p[MODEL_G] if i == 2 else 0.0
        tau, d = p[LAT_TAU + i], p[LAT_DELAY + i]
        x0, x1, x2 = pos[i], vel[i], st[ST_A + i]
        s0 = t0
        j = _first_breakpoint(p, cmds, st, i, s0)
        while True:
            last = not (j < count and cmds[j, 0] + d < t1)
            s1 = t1 if last else cmds[j, 0] + d
            u = _command_at(p, cmds, st, i, 0.5 * (s0 + s1))
            x0, x1, x2 = _integrate_axis(x0, x1, x2, u, tau, c, bias[i] - g, s1 - s0, p[LAT_MAX_SUBSTEP])
            if last:
                break
            s0 = s1
            j += 1
        out[i], out[3 + i], out[6 + i] = x0, x1, x2


@kernel
def _observe(p, cmds, st, t_s: float, pos, vel, now_a, work) -> None:
    """LatencyAwareOuterLoop._observe from the anchor (the newest sample before this one)."""
    t0 = st[ST_ANCHOR_T]
    span = t_s - t0
    now_t = st[ST_T]
    st[ST_T] = t0
    for i in range(3):
        st[ST_A + i] = st[ST_ANCHOR_A + i]
    _predict(p, cmds, st, st[ST_ANCHOR_X : ST_ANCHOR_X + 3], st[ST_ANCHOR_X + 3 : ST_ANCHOR_X + 6], st[ST_B : ST_B + 3],
             span, work)  # fmt: skip
    st[ST_T] = now_t
    for i in range(3):
        st[ST_A + i] = now_a[i]
    k = py_min(1.0, span / p[LAT_OBSERVER_T])
    b0 = st[ST_B] + k * (vel[0] - work[3]) / span
    b1 = st[ST_B + 1] + k * (vel[1] - work[4]) / span
    st[ST_B], st[ST_B + 1], st[ST_B + 2] = b0, b1, 0.0
    a_z = now_a[2]
    if a_z > THRUST_SCALE_MIN_ACCEL_M_S2:
        s_hat = st[ST_S_HAT] * (1.0 + k * (vel[2] - work[5]) / span / a_z)
        st[ST_S_HAT] = py_min(THRUST_SCALE_HI, py_max(THRUST_SCALE_LO, s_hat))


@kernel
def _sample(p, cmds, st, sampled_s: float, pos, vel, work) -> None:
    """LatencyAwareOuterLoop._sample (never an older sample in-process): the anchor is the state
    used; a new sample advances the model and is observed from the one before."""
    if st[ST_STARTED] == 0.0:  # AutopilotModel.reset(sampled_s, hover); the observer at rest
        st[ST_T] = sampled_s
        cmds[0, 0] = -math.inf
        for i in range(3):
            st[ST_A + i] = p[LAT_HOVER + i]
            cmds[0, 1 + i] = p[LAT_HOVER + i]
            st[ST_B + i] = 0.0
        st[ST_S_HAT] = 1.0
        st[ST_HEAD], st[ST_COUNT] = 0.0, 1.0  # the window holds the steady hover alone
        st[ST_STARTED] = 1.0
    elif sampled_s <= st[ST_ANCHOR_T]:
        return
    else:
        _advance(p, cmds, st, sampled_s)
        _observe(p, cmds, st, sampled_s, pos, vel, st[ST_A : ST_A + 3].copy(), work)
    st[ST_ANCHOR_T] = sampled_s
    for i in range(3):
        st[ST_ANCHOR_X + i], st[ST_ANCHOR_X + 3 + i], st[ST_ANCHOR_A + i] = pos[i], vel[i], st[ST_A + i]


@kernel
def _record(p, cmds, st, t_s: float, a0: float, a1: float, a2: float) -> None:
    """AutopilotModel.record: append, then drop what the window no longer needs."""
    count = int(st[ST_COUNT])
    cmds[count, 0], cmds[count, 1], cmds[count, 2], cmds[count, 3] = t_s, a0, a1, a2
    count += 1
    head = int(st[ST_HEAD])
    horizon = t_s - p[LAT_LONGEST_DELAY] - 1.0
    while count - head > 2 and cmds[head + 1, 0] < horizon:
        head += 1
    st[ST_HEAD], st[ST_COUNT] = head, count


@kernel
def aware_step(p, t: float, sampled_s: float, seen, ad, cmd, work, dt: float, detail, lat):
    """LatencyAwareOuterLoop.step: (END_* code, tilt limited), as outer.outer_step returns them.
    lat: (cmds, st, pred: the prediction's position, velocity, acceleration)."""
    cmds, st, pred = lat
    pos, vel = seen[0:3], seen[3:6]
    if p[METHOD] != METHOD_PD:
        for i in range(3):
            if not (p[LO + i] < pos[i] < p[UP + i]):
                detail[0], detail[1] = i, pos[i]
                return END_OUT_OF_BOUNDS, False
    _sample(p, cmds, st, sampled_s, pos, vel, pred)
    acts_s = t + p[LAT_SETPOINT_DELAY]
    horizon = py_max(0.0, acts_s - st[ST_ANCHOR_T])
    _predict(p, cmds, st, st[ST_ANCHOR_X : ST_ANCHOR_X + 3], st[ST_ANCHOR_X + 3 : ST_ANCHOR_X + 6], st[ST_B : ST_B + 3],
             horizon, pred)  # fmt: skip
    if horizon != 0.0 and p[METHOD] != METHOD_PD:
        for i in range(3):
            margin = INSIDE_SHARE * (p[UP + i] - p[LO + i])
            pred[i] = py_min(py_max(pred[i], p[LO + i] + margin), p[UP + i] - margin)
    if horizon == 0.0:
        for i in range(3):
            pred[i], pred[3 + i] = st[ST_ANCHOR_X + i], st[ST_ANCHOR_X + 3 + i]
    ref = sample(p, acts_s)
    scale = ad[6] if p[METHOD] == METHOD_ADAPTIVE else 1.0
    code, tilt = outer_step(p, pred[0:3], pred[3:6], ref, ad, cmd, work, dt, detail)
    if code != END_NONE:
        return code, tilt
    k = st[ST_S_HAT] * scale / p[MODEL_MASS]
    _record(p, cmds, st, t, k * work[19], k * work[20], k * work[21])
    return code, tilt
