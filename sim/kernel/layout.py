"""Where each number sits in a flight's parameter vector (the kernel's only input besides the
link's draws): plain ints, importable without numba. `pack.py` fills the vector from a Config;
the compiled code reads it by these names (numba freezes module-level ints as constants). The
outer law's slots come first, as offboard.kernel.layout places them (the compiled law is shared
with the runner); the simulated flight's follow."""

from __future__ import annotations

from offboard.kernel.layout import *  # noqa: F403 (the law's slots, options and end codes)
from offboard.kernel.layout import LAW_SIZE, TRAJ_SIZE, Slots

_slots = Slots(LAW_SIZE)


def _slot(name: str, size: int = 1) -> int:
    return _slots(size)


# -- options (whole numbers stored as floats) ---------------------------------------------------
ATT_SQRT = _slot("att_sqrt")  # attitude error form: 1 sqrt, 0 paper
ATT_ROBUST_NORM = _slot("att_robust_norm")
TRAJ_KIND = _slot("traj_kind")  # TRAJ_* below
INNER_MODEL = _slot("inner_model")  # 1: the identified inner loop (sim.inner_loop_model)
IMPAIRED = _slot("impaired")  # 1: the impaired link (sim.link_impairment)
# -- timing ---------------------------------------------------------------------------------------
DT = _slot("dt")  # outer period, s
N_STEPS = _slot("n_steps")  # outer periods flown (rows: n_steps + 1)
INNER_DT = _slot("inner_dt")
PLANT_DT = _slot("plant_dt")
SUBSTEPS = _slot("substeps")  # plant steps per inner period
INNER_PER_OUTER = _slot("inner_per_outer")  # Airframe.inner_steps_for(dt)
# -- initial state ----------------------------------------------------------------------------------
X0 = _slot("x0", 3)
R0 = _slot("r0", 9)
# -- bounds: the box a flight is lost outside --------------------------------------------------------
FAR_LO = _slot("far_lo", 3)
FAR_HI = _slot("far_hi", 3)
# -- the inner law (sim.airframe flying offboard.control.attitude) -------------------------------
J_NOM = _slot("j_nom", 3)
K3 = _slot("k3", 3)
K4 = _slot("k4", 3)
A_LAMBDA = _slot("a_lambda")
A_SIGMA = _slot("a_sigma")
A_DGAIN = _slot("a_dgain", 3)
A_DCROSS = _slot("a_dcross")
A_DMAX = _slot("a_dmax")
A_FREEZE_SQ = _slot("a_freeze_sq")
# -- the plant: sim.dynamics.plant_constants, in its order --------------------------------------
PLANT = _slot("plant", 27)
# -- the reference: TRAJ_* parameters, see trajectory.py ---------------------------------------
TRAJ = _slot("traj", TRAJ_SIZE)
# -- the identified inner loop: per axis (roll, pitch, yaw) AXIS_SIZE numbers, then the thrust --
AXIS_SIZE = 8  # second order flag, delay in periods, tau, exp(-dt/tau), wn, zeta, gain, y0
AXES = _slot("axes", 3 * AXIS_SIZE)
THR_DELAY_N = _slot("thr_delay_n")
THR_TAU = _slot("thr_tau")
THR_A = _slot("thr_a")
IL_MAX_THRUST = _slot("il_max_thrust")
IL_MASS = _slot("il_mass")
IL_ACCEL_PER_NORM = _slot("il_accel_per_norm")
IL_HOVER = _slot("il_hover")
IL_G = _slot("il_g")
# -- the impaired link ----------------------------------------------------------------------------
STALE_S = _slot("stale_s")
TIMEOUT_S = _slot("timeout_s")
TEL_LATENCY_S = _slot("tel_latency_s")
HOVER_THRUST = _slot("hover_thrust")  # the command held before the first setpoint arrives
# -- the latency-aware law (offboard.control.latency; its predictor's slots are the law's) -------
LAT_AWARE = _slot("lat_aware")  # 1: [latency] aware
WORST_AGE_S = _slot("worst_age_s")  # [latency] worst_age_s (inf without [latency])

SIZE = _slots.size


# How a flight ended (the kernel's end code; batch.py words it as sim.closed_loop does)
END_NON_FINITE = 1
END_LOST = 2  # a whole bounds width outside the bounds
END_STALE_TELEMETRY = 7  # failsafe; detail: age, s
END_SETPOINT_TIMEOUT = 8  # failsafe; detail: gap, s
END_WORST_AGE = 9  # failsafe ([latency] worst_age_s); detail: age, s
DETAIL_SIZE = 4
