"""The autopilot model of the predictors (offboard.control.compensation.AutopilotModel, with
_integrate_axis) and the latency-aware outer loop (offboard.control.latency.LatencyAwareOuterLoop),
operation for operation.

The commands sent are rows of `cmds` (time, thrust acceleration 3), the deque of the reference
being the window [head, count) of it (compacted to the front when the array is full: a long flight
needs no more rows than the model's horizon holds). While the send times never decrease (every
in-process flight, and a runner whose clock does not step back) the newest command at or before a
time is found from the newest end, as the reference's forward scan finds it then; once one
decreases the reference's own forward scan is used, so the answer is the reference's either way.

The aware law's samples used (the reference's anchors, newest last, kept ANCHOR_HISTORY_S) are
rows of `anchors` (time, position 3, velocity 3, the model's thrust acceleration 3), likewise a
window; `st` holds the rest of both laws' state (the ST_* slots)."""

from __future__ import annotations

import math

from offboard.kernel.jit import kernel
from offboard.kernel.layout import (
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
    METHOD_PD,
    MODEL_DRAG,
    MODEL_G,
    MODEL_MASS,
    UP,
)
from offboard.kernel.outer import (
    WORK_LIMITED,
    advance_adaptive,
    command_from_accel,
    position_law,
    thrust_scale,
)
from offboard.kernel.pymath import py_max, py_min

# st: the model's time and thrust acceleration (3), its window of cmds, whether the send times
# never decreased, whether a segment's command is read at its middle (the aware law's
# _CommandReplay) or at its start (the compensated loop's AutopilotModel)
ST_T, ST_A, ST_HEAD, ST_COUNT, ST_MONO, ST_MID = 0, 1, 4, 5, 6, 7
# the aware law: the observer's b (3) and s_hat, the window of anchors, older samples seen, the
# last horizon
ST_B, ST_S_HAT, ST_AHEAD, ST_ACOUNT, ST_OLDER, ST_HORIZON = 8, 11, 12, 13, 14, 15
ST_SIZE = 40  # (the compensated loop's slots follow: offboard/kernel/compensation.py)
ANCHOR_SIZE = 10  # time, position 3, velocity 3, the model's thrust acceleration 3
ANCHOR_CAPACITY = 4096  # samples within ANCHOR_HISTORY_S (8 kHz of telemetry); beyond, the oldest go
ANCHOR_HISTORY_S = 0.5  # offboard.control.latency.ANCHOR_HISTORY_S
THRUST_SCALE_MIN_ACCEL_M_S2 = 2.5  # offboard.control.latency
THRUST_SCALE_LO, THRUST_SCALE_HI = 0.25, 4.0
INSIDE_SHARE = 1e-3  # offboard.control.compensation._INSIDE_SHARE


@kernel
def model_reset(p, cmds, st, t_s: float, mid: bool) -> None:
    """AutopilotModel.reset(t_s, the steady hover): every past command and the model's a at hover."""
    st[ST_T] = t_s
    cmds[0, 0] = -math.inf
    for i in range(3):
        st[ST_A + i] = p[LAT_HOVER + i]
        cmds[0, 1 + i] = p[LAT_HOVER + i]
    st[ST_HEAD], st[ST_COUNT], st[ST_MONO], st[ST_MID] = 0.0, 1.0, 1.0, 1.0 if mid else 0.0


@kernel
def command_at(p, cmds, st, axis: int, t_s: float) -> float:
    """AutopilotModel.command_at: the command axis `axis` receives at t_s (the one sent `delay`
    earlier, held)."""
    s = t_s - p[LAT_DELAY + axis]
    head, count = int(st[ST_HEAD]), int(st[ST_COUNT])
    if st[ST_MONO] != 0.0:
        j = count - 1
        while j > head and cmds[j, 0] > s:
            j -= 1
        return cmds[j, 1 + axis]
    value = cmds[head, 1 + axis]
    for j in range(head, count):
        if cmds[j, 0] > s:
            break
        value = cmds[j, 1 + axis]
    return value


@kernel
def _segment_command(p, cmds, st, axis: int, s0: float, s1: float) -> float:
    """segment_command: at the segment's start (AutopilotModel) or middle (_CommandReplay)."""
    if st[ST_MID] != 0.0:
        return command_at(p, cmds, st, axis, 0.5 * (s0 + s1))
    return command_at(p, cmds, st, axis, s0)


@kernel
def _first_row(p, cmds, st, axis: int, t0: float) -> int:
    """Where the scan for breakpoints after t0 starts: with send times that never decrease, the
    first row whose action time (send time + delay) is after t0; else the window's head."""
    head, count = int(st[ST_HEAD]), int(st[ST_COUNT])
    if st[ST_MONO] == 0.0:
        return head
    d = p[LAT_DELAY + axis]
    j = count
    while j > head and t0 < cmds[j - 1, 0] + d:
        j -= 1
    return j


@kernel
def _next_breakpoint(p, cmds, st, axis: int, j: int, t0: float, t1: float) -> tuple[int, float, bool]:
    """AutopilotModel.breakpoints as an iterator: (the row after it, the next breakpoint in (t0,
    t1) from row j on, False), or (count, t1, True) when there is none."""
    d = p[LAT_DELAY + axis]
    count = int(st[ST_COUNT])
    mono = st[ST_MONO] != 0.0
    while j < count:
        b = cmds[j, 0] + d
        if t0 < b < t1:
            return j + 1, b, False
        if mono and not b < t1:
            break
        j += 1
    return count, t1, True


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
def model_advance(p, cmds, st, t_s: float) -> None:
    """AutopilotModel.advance: the model's a moved to t_s (the input held between breakpoints)."""
    t0 = st[ST_T]
    if t_s <= t0:
        return
    for i in range(3):
        tau = p[LAT_TAU + i]
        a = st[ST_A + i]
        s0 = t0
        j = _first_row(p, cmds, st, i, t0)
        while True:
            j, s1, last = _next_breakpoint(p, cmds, st, i, j, t0, t_s)
            u = _segment_command(p, cmds, st, i, s0, s1)
            a = u if tau <= 0.0 else u + (a - u) * math.exp(-(s1 - s0) / tau)
            if last:
                break
            s0 = s1
        st[ST_A + i] = a
    st[ST_T] = t_s


@kernel
def model_predict(p, cmds, st, pos, vel, bias, horizons, out) -> None:
    """AutopilotModel.predict from (pos, vel) at the model's time over horizons (3) per axis, with
    the acceleration the model does not explain (bias, 3), into out (position 3, velocity 3,
    thrust acceleration 3)."""
    t0 = st[ST_T]
    for i in range(3):
        c = p[MODEL_DRAG + i] / p[MODEL_MASS]
        g = p[MODEL_G] if i == 2 else 0.0
        tau = p[LAT_TAU + i]
        t1 = t0 + horizons[i]
        x0, x1, x2 = pos[i], vel[i], st[ST_A + i]
        s0 = t0
        j = _first_row(p, cmds, st, i, t0)
        while True:
            j, s1, last = _next_breakpoint(p, cmds, st, i, j, t0, t1)
            u = _segment_command(p, cmds, st, i, s0, s1)
            x0, x1, x2 = _integrate_axis(x0, x1, x2, u, tau, c, bias[i] - g, s1 - s0, p[LAT_MAX_SUBSTEP])
            if last:
                break
            s0 = s1
        out[i], out[3 + i], out[6 + i] = x0, x1, x2


@kernel
def model_record(p, cmds, st, t_s: float, a0: float, a1: float, a2: float) -> None:
    """AutopilotModel.record: append, then drop what the window no longer needs."""
    head, count = int(st[ST_HEAD]), int(st[ST_COUNT])
    if count == cmds.shape[0]:  # full: the window to the front (nothing else moves)
        for j in range(head, count):
            for c in range(4):
                cmds[j - head, c] = cmds[j, c]
        head, count = 0, count - head
    if t_s < cmds[count - 1, 0]:
        st[ST_MONO] = 0.0
    cmds[count, 0], cmds[count, 1], cmds[count, 2], cmds[count, 3] = t_s, a0, a1, a2
    count += 1
    horizon = t_s - p[LAT_LONGEST_DELAY] - 1.0
    while count - head > 2 and cmds[head + 1, 0] < horizon:
        head += 1
    st[ST_HEAD], st[ST_COUNT] = head, count


@kernel
def inside(p, x: float, i: int) -> float:
    """compensation._inside for one axis (Methods 1 and 2; PD has no domain)."""
    if p[METHOD] == METHOD_PD:
        return x
    margin = INSIDE_SHARE * (p[UP + i] - p[LO + i])
    return py_min(py_max(x, p[LO + i] + margin), p[UP + i] - margin)


@kernel
def check_inside(p, pos, detail) -> int:
    """AxisBarrier.check of a measured position on each axis in turn (not for PD)."""
    if p[METHOD] != METHOD_PD:
        for i in range(3):
            if not (p[LO + i] < pos[i] < p[UP + i]):
                detail[0], detail[1] = i, pos[i]
                return END_OUT_OF_BOUNDS
    return END_NONE


@kernel
def _observe(p, cmds, st, anchors, row: int, t_s: float, vel, work) -> None:
    """LatencyAwareOuterLoop._observe from the anchor in `row`."""
    t0 = anchors[row, 0]
    span = t_s - t0
    now_t = st[ST_T]
    now_a0, now_a1, now_a2 = st[ST_A], st[ST_A + 1], st[ST_A + 2]
    st[ST_T] = t0
    for i in range(3):
        st[ST_A + i] = anchors[row, 7 + i]
    hz = (span, span, span)
    model_predict(p, cmds, st, anchors[row, 1:4], anchors[row, 4:7], st[ST_B : ST_B + 3], hz, work)
    st[ST_T] = now_t
    st[ST_A], st[ST_A + 1], st[ST_A + 2] = now_a0, now_a1, now_a2
    k = py_min(1.0, span / p[LAT_OBSERVER_T])
    b0 = st[ST_B] + k * (vel[0] - work[3]) / span
    b1 = st[ST_B + 1] + k * (vel[1] - work[4]) / span
    st[ST_B], st[ST_B + 1], st[ST_B + 2] = b0, b1, 0.0
    a_z = now_a2
    if a_z > THRUST_SCALE_MIN_ACCEL_M_S2:
        s_hat = st[ST_S_HAT] * (1.0 + k * (vel[2] - work[5]) / span / a_z)
        st[ST_S_HAT] = py_min(THRUST_SCALE_HI, py_max(THRUST_SCALE_LO, s_hat))


@kernel
def aware_reset(st) -> None:
    """LatencyAwareOuterLoop.reset: no sample, no command; the observer at rest."""
    st[ST_AHEAD], st[ST_ACOUNT], st[ST_OLDER], st[ST_HORIZON] = 0.0, 0.0, 0.0, 0.0
    st[ST_B], st[ST_B + 1], st[ST_B + 2], st[ST_S_HAT] = 0.0, 0.0, 0.0, 1.0


@kernel
def _sample(p, cmds, st, anchors, sampled_s: float, pos, vel, work) -> int:
    """LatencyAwareOuterLoop._sample: the row of the newest sample so far (time never moves back);
    a new one is observed from the one before it, an older one from the newest sample before it,
    the first starts the model steady at hover."""
    head, count = int(st[ST_AHEAD]), int(st[ST_ACOUNT])
    if count == head:
        model_reset(p, cmds, st, sampled_s, True)
    elif sampled_s <= anchors[count - 1, 0]:
        if sampled_s < anchors[count - 1, 0]:
            st[ST_OLDER] += 1.0
            j = count - 1
            while j >= head and not anchors[j, 0] < sampled_s:
                j -= 1
            if j >= head:
                _observe(p, cmds, st, anchors, j, sampled_s, vel, work)
        return count - 1
    else:
        model_advance(p, cmds, st, sampled_s)
        _observe(p, cmds, st, anchors, count - 1, sampled_s, vel, work)
    if count == anchors.shape[0]:  # full: the window to the front (or, beyond the capacity, the oldest go)
        keep = min(count - head, anchors.shape[0] - 1)
        for j in range(keep):
            for c in range(ANCHOR_SIZE):
                anchors[j, c] = anchors[count - keep + j, c]
        head, count = 0, keep
    anchors[count, 0] = sampled_s
    for i in range(3):
        anchors[count, 1 + i], anchors[count, 4 + i], anchors[count, 7 + i] = pos[i], vel[i], st[ST_A + i]
    count += 1
    while count - head > 2 and anchors[head, 0] < sampled_s - ANCHOR_HISTORY_S:
        head += 1
    st[ST_AHEAD], st[ST_ACOUNT] = head, count
    return count - 1


@kernel
def aware_step(p, now_s: float, sampled_s: float, seen, ref, dt: float, law, lat) -> int:
    """LatencyAwareOuterLoop.step on the state seen (position, velocity): an END_* code; law =
    (ad, cmd, work, detail) as outer.outer_step leaves them; ref is the reference at now_s +
    setpoint_delay_s. lat: (cmds, st, anchors, pred: the prediction's position, velocity,
    acceleration, st_p: the state the law is evaluated on, position and velocity)."""
    ad, cmd, work, detail = law
    cmds, st, anchors, pred, st_p = lat
    pos, vel = seen[0:3], seen[3:6]
    code = check_inside(p, pos, detail)
    if code != END_NONE:
        return code
    row = _sample(p, cmds, st, anchors, sampled_s, pos, vel, pred)
    acts_s = now_s + p[LAT_SETPOINT_DELAY]
    horizon = py_max(0.0, acts_s - anchors[row, 0])
    st[ST_HORIZON] = horizon
    hz = (horizon, horizon, horizon)
    model_predict(p, cmds, st, anchors[row, 1:4], anchors[row, 4:7], st[ST_B : ST_B + 3], hz, pred)
    for i in range(3):
        if horizon == 0.0:
            st_p[i], st_p[3 + i] = anchors[row, 1 + i], anchors[row, 4 + i]
        else:
            st_p[i], st_p[3 + i] = inside(p, pred[i], i), pred[3 + i]
    code, axis, value = position_law(p, st_p[0:3], st_p[3:6], ref, ad, work)
    if code != END_NONE:
        detail[0], detail[1] = axis, value
        return code
    scale = thrust_scale(p, ad)
    code = command_from_accel(p, work[0], work[1], work[2], ref, scale, cmd, work, detail)
    if code != END_NONE:
        return code
    k = st[ST_S_HAT] * scale / p[MODEL_MASS]
    f = work[WORK_LIMITED : WORK_LIMITED + 3]
    model_record(p, cmds, st, now_s, k * f[0], k * f[1], k * f[2])
    advance_adaptive(p, ad, work, dt)
    return END_NONE
