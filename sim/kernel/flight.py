"""One flight: sim.closed_loop.run, row for row (the outer law at outer_hz holding its command
over the airframe: the inner law at inner_hz, the RK4 plant at plant_hz), on the direct or the
impaired link (sim.link_impairment.ImpairedLink)."""

from __future__ import annotations

import math

import numpy as np

from offboard.kernel.latency import ANCHOR_CAPACITY, ANCHOR_SIZE, ST_SIZE, aware_reset, aware_step
from offboard.kernel.outer import WORK_SIZE, WORK_TILT, outer_step
from sim.kernel.inner import CMD_SIZE, attitude_law, identified_step
from sim.kernel.jit import entry_kernel, inline_kernel, kernel
from sim.kernel.layout import (
    DT,
    END_LOST,
    END_NON_FINITE,
    END_NONE,
    END_SETPOINT_TIMEOUT,
    END_STALE_TELEMETRY,
    END_WORST_AGE,
    FAR_HI,
    FAR_LO,
    HOVER_THRUST,
    IMPAIRED,
    INNER_DT,
    INNER_MODEL,
    INNER_PER_OUTER,
    LAT_AWARE,
    LAT_SETPOINT_DELAY,
    N_STEPS,
    PLANT_DT,
    R0,
    STALE_S,
    SUBSTEPS,
    TEL_LATENCY_S,
    TIMEOUT_S,
    WORST_AGE_S,
    X0,
)
from sim.kernel.linalg import euler_zyx
from sim.kernel.plant import rk4_step
from sim.kernel.pymath import py_min
from sim.kernel.trajectory import sample

ARRIVAL_TOLERANCE_S = 1e-9  # sim.link_impairment.ARRIVAL_TOLERANCE_S
RENORMALIZE_EVERY = 10  # sim.airframe.RENORMALIZE_EVERY
N_COLUMNS = 31  # offboard.records.record.COLUMNS
# the airframe's own numbers, af: time, inner periods, plant steps, the last torque (3), the time
# it started at (s: Airframe's t0_s, 0 in a flight), the last collective thrust (N)
AF_T, AF_INNER, AF_PLANT, AF_TAU, AF_T0, AF_THRUST = 0, 1, 2, 3, 6, 7
AF_SIZE = 8


@inline_kernel
def _plant_steps(p, x, u, af) -> None:
    """The plant's substeps of one inner period with u held, and the airframe's clock after it."""
    plant_dt = p[PLANT_DT]
    t = af[AF_T]
    count = int(af[AF_PLANT])
    for _ in range(int(p[SUBSTEPS])):
        count += 1
        rk4_step(p, x, t, u, plant_dt, count % RENORMALIZE_EVERY == 0)
        t += plant_dt
    af[AF_PLANT] = count
    af[AF_INNER] += 1.0
    af[AF_T] = af[AF_T0] + af[AF_INNER] * p[INNER_DT]


@kernel
def inner_periods(p, x, cmd, att, af, ms, line, n: int) -> None:
    """n inner periods holding cmd (sim.airframe.Airframe._run, or _run_model for the identified
    loop): the hot loop, one loop per inner law so that each stays small and fast."""
    if p[INNER_MODEL]:
        for _ in range(n):
            u = (identified_step(p, ms, line, cmd, p[INNER_DT], x), 0.0, 0.0, 0.0)
            _plant_steps(p, x, u, af)
            af[AF_THRUST] = u[0]
        af[AF_TAU], af[AF_TAU + 1], af[AF_TAU + 2] = 0.0, 0.0, 0.0
        return
    for _ in range(n):
        tau = attitude_law(p, x, cmd, att, p[INNER_DT])
        _plant_steps(p, x, (cmd[0], tau[0], tau[1], tau[2]), af)
        af[AF_TAU], af[AF_TAU + 1], af[AF_TAU + 2] = tau
    af[AF_THRUST] = cmd[0]


@kernel
def _lost(p, x) -> int:
    for v in x:
        if not math.isfinite(v):
            return END_NON_FINITE
    for i in range(3):
        if not (p[FAR_LO + i] < x[i] < p[FAR_HI + i]):
            return END_LOST
    return END_NONE


@kernel
def _write_row(out, k: int, t: float, x, ref, cmd, af, ad, att, tilt: bool) -> None:
    """sim.closed_loop._row."""
    row = out[k]
    row[0] = t
    for i in range(6):
        row[1 + i] = x[i]
    row[7], row[8], row[9] = ref[0], ref[1], ref[2]
    row[10], row[11], row[12] = euler_zyx((x[6], x[7], x[8], x[9], x[10], x[11], x[12], x[13], x[14]))
    row[13] = ref[9]
    row[14] = cmd[0]
    for i in range(3):
        row[15 + i] = af[AF_TAU + i]
        row[18 + i] = ad[i]
        row[21 + i] = ad[3 + i]
        row[24 + i] = att[i]
        row[27 + i] = att[3 + i]
    row[30] = 1.0 if tilt else 0.0


@kernel
def _nan_rows(out, start: int) -> None:
    """Rows from `start` on are NaN (the flight had ended; out may be uninitialised memory)."""
    for k in range(start, out.shape[0]):
        for j in range(out.shape[1]):
            out[k, j] = math.nan


@kernel
def _write_end_row(out, k: int, t: float, x, ref, finite: bool) -> None:
    """sim.closed_loop._divergence_row: the state that ended the flight, NaN for the rest."""
    row = out[k]
    for j in range(row.shape[0]):
        row[j] = math.nan
    row[0] = t
    for i in range(6):
        row[1 + i] = x[i]
    row[7], row[8], row[9] = ref[0], ref[1], ref[2]
    if finite:
        row[10], row[11], row[12] = euler_zyx((x[6], x[7], x[8], x[9], x[10], x[11], x[12], x[13], x[14]))
    row[13] = ref[9]


@kernel
def _telemetry(p, k: int, link, tel_arrival, tel_lost, hist, seen, detail) -> int:
    """_ImpairedWire.seen: the sample the law sees at tick k into seen (6), or the stale or the
    worst-age failsafe. link: [next sample, newest arrived sample, setpoint queue head, setpoint
    received at, when the sample seen was taken]."""
    dt = p[DT]
    t = k * dt + ARRIVAL_TOLERANCE_S
    nxt, smp = int(link[0]), int(link[1])
    while nxt <= k and tel_arrival[nxt] <= t:
        if not tel_lost[nxt]:
            smp = nxt
        nxt += 1
    link[0], link[1] = nxt, smp
    t_k = k * dt
    sampled_s = smp * dt if smp >= 0 else py_min(t_k - p[TEL_LATENCY_S], 0.0)
    link[4] = sampled_s
    age_s = t_k - sampled_s
    if age_s > p[STALE_S] + ARRIVAL_TOLERANCE_S:
        detail[0] = age_s
        return END_STALE_TELEMETRY
    if age_s > p[WORST_AGE_S] + ARRIVAL_TOLERANCE_S:
        detail[0] = age_s
        return END_WORST_AGE
    for i in range(6):
        seen[i] = hist[smp, i] if smp >= 0 else (p[X0 + i] if i < 3 else 0.0)
    return END_NONE


@kernel
def _advance_impaired(p, k: int, state, link, sp_arrival, sp_lost, sent, held, detail) -> int:
    """_ImpairedWire.advance: send tick k's command, then each inner period fly the newest
    setpoint that has arrived, or end on the offboard-loss timeout. state: (x, att, af, ms, line)."""
    x, att, af, ms, line = state
    dt, inner_dt = p[DT], p[INNER_DT]
    for m in range(int(p[INNER_PER_OUTER])):
        t = k * dt + m * inner_dt
        head = int(link[2])
        while head <= k and (sp_lost[head] or sp_arrival[head] <= t + ARRIVAL_TOLERANCE_S):
            if not sp_lost[head]:
                link[3] = sp_arrival[head]
                _copy(held, sent[head], CMD_SIZE)
            head += 1
        link[2] = head
        if t - link[3] > p[TIMEOUT_S] + ARRIVAL_TOLERANCE_S:
            detail[0] = t - link[3]
            return END_SETPOINT_TIMEOUT
        inner_periods(p, x, held, att, af, ms, line, 1)
    return END_NONE


@kernel
def _copy(dst, src, n: int) -> None:
    """dst[:n] = src[:n], as a loop: a slice assignment would compile numba's shape-mismatch
    message (string formatting: seconds of compile time for nothing)."""
    for i in range(n):
        dst[i] = src[i]


@kernel
def _initial(p, init_ms, init_line):
    """The flight's mutable state: plant x, attitude estimates att, airframe af, identified
    loop's channels ms and delay lines line, outer estimates ad, command cmd, work."""
    x = np.zeros(18)
    for i in range(3):
        x[i] = p[X0 + i]
    for i in range(9):
        x[6 + i] = p[R0 + i]
    ms, line = init_ms.copy(), init_line.copy()
    ad = np.zeros(7)
    ad[6] = 1.0
    return x, np.zeros(6), np.zeros(AF_SIZE), ms, line, ad, np.zeros(CMD_SIZE), np.zeros(WORK_SIZE)


@entry_kernel
def fly_one(p, init_ms, init_line, draws, out, detail) -> tuple[int, int, float]:
    """Fly one flight into out (rows x N_COLUMNS; every value written, NaN after the end):
    (rows flown, END_* code, end time s). init_ms / init_line: the identified loop's channels at
    rest (pack.py); draws: the link's (telemetry arrival, lost, setpoint arrival, lost), each one
    number per tick."""
    x, att, af, ms, line, ad, cmd, work = _initial(p, init_ms, init_line)
    n_steps, dt, impaired = int(p[N_STEPS]), p[DT], p[IMPAIRED] != 0.0
    n_hist = n_steps + 1 if impaired else 1
    hist, sent = np.zeros((n_hist, 6)), np.zeros((n_hist, CMD_SIZE))
    held, seen, link = np.zeros(CMD_SIZE), np.zeros(6), np.zeros(5)
    link[1] = -1.0  # no telemetry sample yet
    aware = p[LAT_AWARE] != 0.0
    cmds = np.zeros((n_steps + 2 if aware else 1, 4))  # the latency-aware law's commands sent
    lat_state, pred, st_p = np.zeros(ST_SIZE), np.zeros(9), np.zeros(6)
    anchors = np.zeros((ANCHOR_CAPACITY if aware else 1, ANCHOR_SIZE))
    aware_reset(lat_state)
    held[0] = p[HOVER_THRUST]
    for i in range(9):
        held[1 + i] = p[R0 + i]
    for k in range(n_steps + 1):
        t = k * dt
        ref = sample(p, t)
        code = _lost(p, x)
        if code == END_NONE and impaired:
            _copy(hist[k], x, 6)
            code = _telemetry(p, k, link, draws[0], draws[1], hist, seen, detail)
        elif code == END_NONE:
            _copy(seen, x, 6)
        tilt = False
        if code == END_NONE and aware:
            sampled_s = link[4] if impaired else t
            ref_acts = sample(p, t + p[LAT_SETPOINT_DELAY])
            lat = (cmds, lat_state, anchors, pred, st_p)
            code = aware_step(p, t, sampled_s, seen, ref_acts, dt, (ad, cmd, work, detail), lat)
            tilt = work[WORK_TILT] != 0.0
        elif code == END_NONE:
            code, tilt = outer_step(p, seen[0:3], seen[3:6], ref, ad, cmd, work, dt, detail)
        if code != END_NONE:
            _write_end_row(out, k, t, x, ref, code != END_NON_FINITE)
            _nan_rows(out, k + 1)
            return k + 1, code, t
        _write_row(out, k, t, x, ref, cmd, af, ad, att, tilt)
        if k == n_steps:
            break
        if impaired:
            if not draws[3][k]:
                _copy(sent[k], cmd, CMD_SIZE)
            code = _advance_impaired(p, k, (x, att, af, ms, line), link, draws[2], draws[3], sent, held, detail)
            if code != END_NONE:
                _nan_rows(out, k + 1)
                return k + 1, code, t + dt
        else:
            inner_periods(p, x, cmd, att, af, ms, line, int(p[INNER_PER_OUTER]))
    _nan_rows(out, n_steps + 1)
    return n_steps + 1, END_NONE, math.nan
