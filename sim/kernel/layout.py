"""Where each number sits in a flight's parameter vector (the kernel's only input besides the
link's draws): plain ints, importable without numba. `pack.py` fills the vector from a Config;
the compiled code reads it by these names (numba freezes module-level ints as constants)."""

from __future__ import annotations

_names: list[tuple[str, int]] = []


def _slot(name: str, size: int = 1) -> int:
    start = sum(n for _, n in _names)
    _names.append((name, size))
    return start


# -- options (whole numbers stored as floats) ---------------------------------------------------
METHOD = _slot("method")  # METHOD_* below
BARRIER_PAPER = _slot("barrier_paper")  # 1: the paper's barrier form, 0: centered
ROBUST_NORM = _slot("robust_norm")  # position law's robust term: 1 norm, 0 per axis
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
# -- bounds -----------------------------------------------------------------------------------------
LO = _slot("lo", 3)
UP = _slot("up", 3)
CENTER = _slot("center", 3)
HALF_W = _slot("half_w", 3)
FAR_LO = _slot("far_lo", 3)
FAR_HI = _slot("far_hi", 3)
# -- nominal model and the outer laws ------------------------------------------------------------
MODEL_MASS = _slot("model_mass")
MODEL_DRAG = _slot("model_drag", 3)
MODEL_G = _slot("model_g")
K1 = _slot("k1", 3)
K2 = _slot("k2", 3)
LAMBDA = _slot("lambda")
SIGMA = _slot("sigma")
DGAIN = _slot("dgain", 3)
DMAX = _slot("dmax")
TGAIN = _slot("tgain")
TS_MIN = _slot("ts_min")
TS_MAX = _slot("ts_max")
CROSS_W = _slot("cross_w")
KP = _slot("kp", 3)
KD = _slot("kd", 3)
TAN_TILT = _slot("tan_tilt")
THRUST_MIN = _slot("thrust_min")
THRUST_MAX = _slot("thrust_max")
THRUST_MAX_SQ = _slot("thrust_max_sq")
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
TRAJ = _slot("traj", 10)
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
# -- the latency-aware law (offboard.control.latency; sim/kernel/latency.py) ---------------------
LAT_AWARE = _slot("lat_aware")  # 1: [latency] aware
WORST_AGE_S = _slot("worst_age_s")  # [latency] worst_age_s (inf without [latency])
LAT_SETPOINT_DELAY = _slot("lat_setpoint_delay")
LAT_DELAY = _slot("lat_delay", 3)  # the predictor's channel delay per axis (x, y horizontal, z vertical), s
LAT_TAU = _slot("lat_tau", 3)  # its lag per axis, s
LAT_LONGEST_DELAY = _slot("lat_longest_delay")
LAT_MAX_SUBSTEP = _slot("lat_max_substep")
LAT_OBSERVER_T = _slot("lat_observer_t")
LAT_HOVER = _slot("lat_hover", 3)  # the model's steady thrust acceleration before any command
# 2.0, read at run time: math.pow(x, TWO) is libm's pow as CPython's x ** 2 is (a constant 2.0 would
# be folded to x * x, which differs in the last bit on ~0.1 % of inputs)
TWO = _slot("two")

SIZE = sum(n for _, n in _names)

METHOD_ADAPTIVE, METHOD_NON_ADAPTIVE, METHOD_PD = 0, 1, 2
TRAJ_PAPER, TRAJ_HOVER, TRAJ_CIRCLE, TRAJ_FIGURE_EIGHT = 0, 1, 2, 3

# How a flight ended (the kernel's end code; batch.py words it as sim.closed_loop does)
END_NONE = 0  # flew its whole duration
END_NON_FINITE = 1
END_LOST = 2  # a whole bounds width outside the bounds
END_OUT_OF_BOUNDS = 3  # detail: axis, value
END_NON_FINITE_COMMAND = 4  # detail: the force
END_NORMALIZE = 5  # the thrust direction could not be normalised (a NaN in the law)
END_OVERFLOW = 6  # x ** 2 overflowed in the law (the norm robust form)
END_STALE_TELEMETRY = 7  # failsafe; detail: age, s
END_SETPOINT_TIMEOUT = 8  # failsafe; detail: gap, s
END_WORST_AGE = 9  # failsafe ([latency] worst_age_s); detail: age, s
DETAIL_SIZE = 4
