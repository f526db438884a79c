"""The compensated outer loop (offboard.control.compensation.CompensatedOuterLoop with its
AutopilotModel, VelocityConsistency, _law_rate, _through_lag, _reference_rate and _body_rate),
operation for operation, on the model of latency.py (its segments read at their start).

The reference is sampled by the caller (it is any Python reference): refs is (3, 12), row 0 the
mixed reference at the law's times (per axis: t + that axis's horizon; compensation._mixed_reference),
rows 1 and 2 the same at those times - h and + h (h = derivative_step_s), which is what both
_law_rate and _reference_rate sample."""

from __future__ import annotations

import math

from offboard.kernel.jit import kernel
from offboard.kernel.latency import (
    ST_A,
    ST_T,
    check_inside,
    inside,
    model_advance,
    model_predict,
    model_record,
    model_reset,
)
from offboard.kernel.layout import (
    COMP_CROSSOVER,
    COMP_H,
    COMP_INVERT_LAG,
    COMP_LAG_GAIN,
    COMP_PREDICT,
    COMP_RATE_FF,
    END_NONE,
    END_NORMALIZE,
    END_OUT_OF_BOUNDS,
    END_OVERFLOW,
    LAT_DELAY,
    LAT_OBSERVER_T,
    LAT_TAU,
    METHOD,
    METHOD_ADAPTIVE,
    MODEL_DRAG,
    MODEL_G,
    MODEL_MASS,
)
from offboard.kernel.linalg import mat_T_mul
from offboard.kernel.outer import (
    WORK_D_RATE,
    WORK_EPS2,
    WORK_LIMITED,
    advance_adaptive,
    command_from_accel,
    limit_thrust_vector,
    position_law,
    rotation_from_thrust_and_yaw,
    square,
    thrust_scale,
)
from offboard.kernel.pymath import py_min
from offboard.kernel.trajectory import mixed

# st (after latency.py's slots): the velocity filter's bias (3), whether it has a previous sample,
# its time and position (3); the observer's b (3); the previous state observed: whether there is
# one, its time, position and velocity (6), the model's thrust acceleration then (3)
ST_VF_B, ST_VF_HAS, ST_VF_T, ST_VF_POS = 16, 19, 20, 21
ST_OB, ST_PREV_HAS, ST_PREV_T, ST_PREV_X, ST_PREV_A = 24, 27, 28, 29, 35
# work2: the law at +-h (outer.WORK_SIZE), its state (7: the adaptive state, 3 + 3: the state), the
# command's acceleration (3)
WORK2_ACCEL = 37
WORK2_SIZE = 40


@kernel
def comp_reset(p, cmds, st, t_s: float) -> None:
    """CompensatedOuterLoop.reset(t_s, the steady hover)."""
    model_reset(p, cmds, st, t_s, False)
    for i in range(3):
        st[ST_VF_B + i], st[ST_OB + i] = 0.0, 0.0
    st[ST_VF_HAS], st[ST_PREV_HAS] = 0.0, 0.0


@kernel
def _correct_velocity(p, st, t_s: float, pos, vel, out) -> None:
    """VelocityConsistency.correct: the velocity the law damps on into out[0:3]."""
    has, t0 = st[ST_VF_HAS] != 0.0, st[ST_VF_T]
    p0 = (st[ST_VF_POS], st[ST_VF_POS + 1], st[ST_VF_POS + 2])
    st[ST_VF_HAS], st[ST_VF_T] = 1.0, t_s
    for i in range(3):
        st[ST_VF_POS + i] = pos[i]
    if has and t_s > t0:
        dt = t_s - t0
        k = py_min(1.0, dt / p[COMP_CROSSOVER])
        for i in range(3):
            b = st[ST_VF_B + i]
            st[ST_VF_B + i] = b + k * ((vel[i] - (pos[i] - p0[i]) / dt) - b)
    for i in range(3):
        out[i] = vel[i] - st[ST_VF_B + i]


@kernel
def _observe(p, cmds, st, t_s: float, pos, vel, d_hat, work) -> None:
    """CompensatedOuterLoop._observe: b (ST_OB) from the model flown from the previous state."""
    has, t0 = st[ST_PREV_HAS] != 0.0, st[ST_PREV_T]
    prev = (st[ST_PREV_X], st[ST_PREV_X + 1], st[ST_PREV_X + 2], st[ST_PREV_X + 3], st[ST_PREV_X + 4],
            st[ST_PREV_X + 5])  # fmt: skip
    a0 = (st[ST_PREV_A], st[ST_PREV_A + 1], st[ST_PREV_A + 2])
    st[ST_PREV_HAS], st[ST_PREV_T] = 1.0, t_s
    for i in range(3):
        st[ST_PREV_X + i], st[ST_PREV_X + 3 + i], st[ST_PREV_A + i] = pos[i], vel[i], st[ST_A + i]
    if not has or t_s <= t0:
        return
    span = t_s - t0
    now_t, now_a = st[ST_T], (st[ST_A], st[ST_A + 1], st[ST_A + 2])
    st[ST_T] = t0
    for i in range(3):
        st[ST_A + i] = a0[i]
    b = (st[ST_OB], st[ST_OB + 1], st[ST_OB + 2])
    bias = (d_hat[0] + b[0], d_hat[1] + b[1], d_hat[2] + b[2])
    model_predict(p, cmds, st, prev[0:3], prev[3:6], bias, (span, span, span), work)
    st[ST_T] = now_t
    for i in range(3):
        st[ST_A + i] = now_a[i]
    k = py_min(1.0, span / p[LAT_OBSERVER_T])
    for i in range(3):
        st[ST_OB + i] = b[i] + k * (vel[i] - work[3 + i]) / span


@kernel
def _law_rate(p, st_p, pred, refs, ad, bias, work2) -> tuple[int, float, float, float]:
    """CompensatedOuterLoop._law_rate: (END_NONE or END_OVERFLOW, d a_des / dt) by a central
    difference of the law over +-h (no lead at the domain's edge)."""
    h = p[COMP_H]
    m, g = p[MODEL_MASS], p[MODEL_G]
    acc = (
        pred[6] - 0.0 - p[MODEL_DRAG] / m * st_p[3] + bias[0],
        pred[7] - 0.0 - p[MODEL_DRAG + 1] / m * st_p[4] + bias[1],
        pred[8] - g - p[MODEL_DRAG + 2] / m * st_p[5] + bias[2],
    )
    smooth = work2[24:31]  # the robust term left out: no eta_hat, the disturbance estimate kept
    for i in range(7):
        smooth[i] = ad[i] if 3 <= i < 6 else (1.0 if i == 6 else 0.0)
    lo = (0.0, 0.0, 0.0)
    for end in range(2):
        k = (-1.0 if end == 0 else 1.0) * h
        pos = work2[31:34]
        vel = work2[34:37]
        for i in range(3):
            pos[i] = inside(p, st_p[i] + k * st_p[3 + i] + 0.5 * k * k * acc[i], i)
            vel[i] = st_p[3 + i] + k * acc[i]
        code, _, _ = position_law(p, pos, vel, refs[1 + end], smooth, work2)
        if code == END_OUT_OF_BOUNDS:
            return END_NONE, 0.0, 0.0, 0.0
        if code != END_NONE:
            return code, 0.0, 0.0, 0.0
        if end == 0:
            lo = (work2[0], work2[1], work2[2])
    return END_NONE, (work2[0] - lo[0]) / (2 * h), (work2[1] - lo[1]) / (2 * h), (work2[2] - lo[2]) / (2 * h)


@kernel
def _reference_rate(p, refs):
    """CompensatedOuterLoop._reference_rate: d/dt of a_ref + g e3 + (A/m) v_ref."""
    h = p[COMP_H]
    m = p[MODEL_MASS]
    lo, hi = refs[1], refs[2]
    return (
        (hi[6] - lo[6] + p[MODEL_DRAG] / m * (hi[3] - lo[3])) / (2 * h),
        (hi[7] - lo[7] + p[MODEL_DRAG + 1] / m * (hi[4] - lo[4])) / (2 * h),
        (hi[8] - lo[8] + p[MODEL_DRAG + 2] / m * (hi[5] - lo[5])) / (2 * h),
    )


@kernel
def _body_rate(p, accel, rate, ref, scale: float) -> tuple[int, float, float, float]:
    """CompensatedOuterLoop._body_rate: (END_NONE or the reference's failure, omega FLU)."""
    h = p[COMP_H]
    r0 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    r1 = r0
    for end in range(2):
        k = -h if end == 0 else h
        c = p[MODEL_MASS] / scale
        fx, fy, fz, _, _ = limit_thrust_vector(
            p, c * (accel[0] + k * rate[0]), c * (accel[1] + k * rate[1]), c * (accel[2] + k * rate[2])
        )
        q0, o0 = square(p, fx)
        q1, o1 = square(p, fy)
        q2, o2 = square(p, fz)
        if o0 or o1 or o2:
            return END_OVERFLOW, 0.0, 0.0, 0.0
        n = math.sqrt(q0 + q1 + q2)
        ok, R = rotation_from_thrust_and_yaw((fx / n, fy / n, fz / n), ref[9] + k * ref[10])
        if not ok:
            return END_NORMALIZE, 0.0, 0.0, 0.0
        if end == 0:
            r0 = R
        else:
            r1 = R
    M = mat_T_mul(r0, r1)
    w = (0.5 * (M[7] - M[5]), 0.5 * (M[2] - M[6]), 0.5 * (M[3] - M[1]))
    return END_NONE, w[0] / (2 * h), w[1] / (2 * h), w[2] / (2 * h)


@kernel
def sample_refs(p, t_s: float, active: bool, refs) -> None:
    """The three mixed reference samples of the module docstring from trajectory.reference_at
    (the wrapper's, offboard.kernel.law.CompiledCompensatedLoop.step, when it samples in Python)."""
    if active and p[COMP_PREDICT] != 0.0:
        times = (t_s + p[LAT_DELAY], t_s + p[LAT_DELAY + 1], t_s + p[LAT_DELAY + 2])
    else:
        times = (t_s + 0.0, t_s + 0.0, t_s + 0.0)
    r = mixed(p, times[0], times[1], times[2])
    for i in range(12):
        refs[0, i], refs[1, i], refs[2, i] = r[i], r[i], r[i]
    if active and (p[COMP_INVERT_LAG] != 0.0 or p[COMP_RATE_FF] != 0.0):
        for row in (1, 2):
            k = (-1.0 if row == 1 else 1.0) * p[COMP_H]
            r = mixed(p, times[0] + k, times[1] + k, times[2] + k)
            for i in range(12):
                refs[row, i] = r[i]


@kernel
def comp_step(p, t_s: float, seen, refs, dt: float, active: bool, law, lat) -> int:
    """CompensatedOuterLoop.step on the state seen (position, velocity): an END_* code; law = (ad,
    cmd, work, detail) as outer.outer_step leaves them. lat: (cmds, st, pred: the prediction's
    position, velocity, acceleration, st_p: the state the law is evaluated on, position and
    velocity, work2: the command's acceleration in work2[WORK2_ACCEL:])."""
    ad, cmd, work, detail = law
    cmds, st, pred, st_p, work2 = lat
    pos, vel = seen[0:3], seen[3:6]
    code = check_inside(p, pos, detail)
    if code != END_NONE:
        return code
    v = st_p[3:6]
    if p[COMP_CROSSOVER] > 0.0:
        _correct_velocity(p, st, t_s, pos, vel, v)
    else:
        for i in range(3):
            v[i] = vel[i]
    adaptive = p[METHOD] == METHOD_ADAPTIVE
    d_hat = (ad[3], ad[4], ad[5]) if adaptive else (0.0, 0.0, 0.0)
    _observe(p, cmds, st, t_s, pos, v, d_hat, pred)
    bias = (d_hat[0] + st[ST_OB], d_hat[1] + st[ST_OB + 1], d_hat[2] + st[ST_OB + 2])
    model_advance(p, cmds, st, t_s)
    ahead = active and p[COMP_PREDICT] != 0.0
    hz = (p[LAT_DELAY], p[LAT_DELAY + 1], p[LAT_DELAY + 2]) if ahead else (0.0, 0.0, 0.0)
    model_predict(p, cmds, st, pos, v, bias, hz, pred)
    for i in range(3):
        st_p[i], st_p[3 + i] = inside(p, pred[i], i), pred[3 + i]
    code, axis, value = position_law(p, st_p[0:3], st_p[3:6], refs[0], ad, work)
    if code != END_NONE:
        detail[0], detail[1] = axis, value
        return code
    accel = work2[WORK2_ACCEL : WORK2_ACCEL + 3]
    for i in range(3):
        accel[i] = work[i]
    lead = active and p[COMP_INVERT_LAG] != 0.0
    if lead:
        code, r0, r1, r2 = _law_rate(p, st_p, pred, refs, ad, bias, work2)
        if code != END_NONE:
            return code
        if adaptive:  # a_des holds -d_hat, which the adaptive law moves
            r0, r1, r2 = r0 - work[WORK_D_RATE], r1 - work[WORK_D_RATE + 1], r2 - work[WORK_D_RATE + 2]
        rate = (r0, r1, r2)
        for i in range(3):  # _through_lag
            tau = p[LAT_TAU + i]
            a, a_des = pred[6 + i], work[i]
            if tau <= 0.0:
                accel[i] = a_des
                continue
            k3 = p[COMP_LAG_GAIN] / tau
            accel[i] = a + tau * (rate[i] - work[WORK_EPS2 + i] - k3 * (a - a_des))
    scale = thrust_scale(p, ad)
    code = command_from_accel(p, accel[0], accel[1], accel[2], refs[0], scale, cmd, work, detail)
    if code != END_NONE:
        return code
    if active and p[COMP_RATE_FF] != 0.0:
        ff = _reference_rate(p, refs)
        code, w0, w1, w2 = _body_rate(p, accel, ff, refs[0], scale)
        if code != END_NONE:
            return code
        cmd[10], cmd[11], cmd[12] = w0, w1, w2
    k = scale / p[MODEL_MASS]
    f = work[WORK_LIMITED : WORK_LIMITED + 3]
    model_record(p, cmds, st, t_s, k * f[0], k * f[1], k * f[2])
    advance_adaptive(p, ad, work, dt)
    return END_NONE
