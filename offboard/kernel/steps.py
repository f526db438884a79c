"""The runner's entry points into the compiled law: one outer step of the plain law, the
compensated loop or the latency-aware loop, on one memory vector `m` (the M_* regions below) that
holds the law's state and its outputs, so that a call crosses from Python with few arguments.

The inputs (the state seen, the reference samples, the adaptive state) come as tuples of floats;
the outputs are read from m by offboard.kernel.law."""

from __future__ import annotations

from offboard.kernel.compensation import WORK2_SIZE, comp_reset, comp_step, sample_refs
from offboard.kernel.jit import entry_kernel, kernel
from offboard.kernel.latency import ST_SIZE, aware_reset, aware_step
from offboard.kernel.layout import LAT_SETPOINT_DELAY, REF_ON
from offboard.kernel.outer import CMD_SIZE, WORK_SIZE, outer_step
from offboard.kernel.trajectory import reference_at

M_AD = 0  # the adaptive state: eta_hat 3, d_hat 3, s_hat
M_CMD = M_AD + 7
M_WORK = M_CMD + CMD_SIZE
M_DETAIL = M_WORK + WORK_SIZE
M_PRED = M_DETAIL + 4  # the prediction: position, velocity, thrust acceleration
M_STP = M_PRED + 9  # the state the law was evaluated on
M_WORK2 = M_STP + 6
M_SEEN = M_WORK2 + WORK2_SIZE
M_REFS = M_SEEN + 6  # 3 reference samples of 12
M_ST = M_REFS + 36
M_SIZE = M_ST + ST_SIZE


@kernel
def _load(m, seen, ad) -> None:
    for i in range(6):
        m[M_SEEN + i] = seen[i]
    for i in range(7):
        m[M_AD + i] = ad[i]


@kernel
def _law(m):
    """(ad, cmd, work, detail) of m."""
    return m[M_AD : M_AD + 7], m[M_CMD : M_CMD + CMD_SIZE], m[M_WORK : M_WORK + WORK_SIZE], m[M_DETAIL : M_DETAIL + 4]


@entry_kernel
def plain_step(p, m, seen, ref, ad, dt: float) -> int:
    """outer_loop.outer_step."""
    _load(m, seen, ad)
    for i in range(12):
        m[M_REFS + i] = ref[i]
    a, cmd, work, detail = _law(m)
    code, _ = outer_step(p, m[M_SEEN : M_SEEN + 3], m[M_SEEN + 3 : M_SEEN + 6], m[M_REFS : M_REFS + 12], a, cmd, work,
                         dt, detail)  # fmt: skip
    return code


@entry_kernel
def compensated_reset(p, m, cmds, t_s: float) -> None:
    comp_reset(p, cmds, m[M_ST : M_ST + ST_SIZE], t_s)


@entry_kernel
def compensated_step(p, m, cmds, t_s: float, seen, refs, ad, dt: float, active: bool) -> int:
    """CompensatedOuterLoop.step; refs: compensation.py's three reference samples, flat (36),
    unless p[REF_ON] (the kernel samples them)."""
    _load(m, seen, ad)
    r = m[M_REFS : M_REFS + 36].reshape((3, 12))
    if p[REF_ON] != 0.0:
        sample_refs(p, t_s, active, r)
    else:
        for i in range(36):
            m[M_REFS + i] = refs[i]
    st, work2 = m[M_ST : M_ST + ST_SIZE], m[M_WORK2 : M_WORK2 + WORK2_SIZE]
    lat = (cmds, st, m[M_PRED : M_PRED + 9], m[M_STP : M_STP + 6], work2)
    return comp_step(p, t_s, m[M_SEEN : M_SEEN + 6], r, dt, active, _law(m), lat)


@entry_kernel
def aware_reset_entry(m) -> None:
    aware_reset(m[M_ST : M_ST + ST_SIZE])


@entry_kernel
def aware_step_entry(p, m, cmds, anchors, now_s: float, sampled_s: float, seen, ref, ad, dt: float) -> int:
    """LatencyAwareOuterLoop.step; ref: the reference at now_s + setpoint_delay_s, unless
    p[REF_ON] (the kernel samples it)."""
    _load(m, seen, ad)
    if p[REF_ON] != 0.0:
        ref = reference_at(p, now_s + p[LAT_SETPOINT_DELAY])
    for i in range(12):
        m[M_REFS + i] = ref[i]
    lat = (cmds, m[M_ST : M_ST + ST_SIZE], anchors, m[M_PRED : M_PRED + 9], m[M_STP : M_STP + 6])
    return aware_step(p, now_s, sampled_s, m[M_SEEN : M_SEEN + 6], m[M_REFS : M_REFS + 12], dt, _law(m), lat)


@entry_kernel
def reference_entry(p, t_s: float):
    """trajectory.reference_at: the phase reference at flight time t_s (a flat 12-tuple)."""
    return reference_at(p, t_s)
