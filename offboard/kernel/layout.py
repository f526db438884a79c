"""Where each number of the outer law sits in a parameter vector (the compiled law's input besides
the state): plain ints, importable without numba. The runner's vector is these LAW_SIZE slots
(offboard.kernel.pack fills it from OuterParams); sim/kernel/layout.py continues the numbering
with the simulated flight's own slots. The compiled code reads it by these names (numba freezes
module-level ints as constants)."""

from __future__ import annotations


class Slots:
    """Consecutive slots from `start`: slot(n) gives the first of n and moves on."""

    def __init__(self, start: int = 0):
        self.size = start

    def __call__(self, size: int = 1) -> int:
        first = self.size
        self.size += size
        return first


_slot = Slots()

# -- options (whole numbers stored as floats) ---------------------------------------------------
METHOD = _slot()  # METHOD_* below
BARRIER_PAPER = _slot()  # 1: the paper's barrier form, 0: centered
ROBUST_NORM = _slot()  # position law's robust term: 1 norm, 0 per axis
# -- bounds (a moving corridor's walls with their rates and accelerations, 0 for fixed bounds) ---
LO = _slot(3)
UP = _slot(3)
CENTER = _slot(3)
HALF_W = _slot(3)
LO_RATE = _slot(3)
UP_RATE = _slot(3)
LO_ACC = _slot(3)
UP_ACC = _slot(3)
# -- nominal model and the outer laws ------------------------------------------------------------
MODEL_MASS = _slot()
MODEL_DRAG = _slot(3)
MODEL_G = _slot()
K1 = _slot(3)
K2 = _slot(3)
LAMBDA = _slot()
SIGMA = _slot()
DGAIN = _slot(3)
DMAX = _slot()
TGAIN = _slot()
TS_MIN = _slot()
TS_MAX = _slot()
CROSS_W = _slot()
KP = _slot(3)
KD = _slot(3)
TAN_TILT = _slot()
THRUST_MIN = _slot()
THRUST_MAX = _slot()
THRUST_MAX_SQ = _slot()
# -- the autopilot model of a predictor (offboard.control.compensation.AutopilotModel): the
# latency-aware law's ([latency] aware) or the compensated loop's ([compensation]) ---------------
LAT_SETPOINT_DELAY = _slot()  # [latency] setpoint_delay_s
LAT_DELAY = _slot(3)  # the model's channel delay per axis (x, y horizontal, z vertical), s
LAT_TAU = _slot(3)  # its lag per axis, s
LAT_LONGEST_DELAY = _slot()
LAT_MAX_SUBSTEP = _slot()
LAT_OBSERVER_T = _slot()
LAT_HOVER = _slot(3)  # the model's steady thrust acceleration before any command
# -- [compensation] (offboard.control.compensation.CompensatedOuterLoop) --------------------------
COMP_PREDICT = _slot()  # predict_delay
COMP_INVERT_LAG = _slot()
COMP_RATE_FF = _slot()
COMP_LAG_GAIN = _slot()
COMP_CROSSOVER = _slot()  # velocity_crossover_s (0: no velocity filter)
COMP_H = _slot()  # derivative_step_s
# -- the runner's phase reference, sampled in the compiled law (trajectory.reference_at) ---------
REF_ON = _slot()  # 1: the kernel samples the reference; 0: the caller gives the samples
REF_T0 = _slot()  # the phase's start: the reference is sampled at t - REF_T0
REF_YAW_OFFSET = _slot()
REF_BLEND = _slot()  # 1: a Blend of REF_A into REF_B; 0: REF_A alone
REF_BLEND_T0 = _slot()
REF_BLEND_DURATION = _slot()
TRAJ_SIZE = 10  # a base reference's numbers (trajectory.base)
REF_PART_SIZE = 6 + TRAJ_SIZE  # kind, shifted, offset 3, the shift's t0, the numbers
REF_A = _slot(REF_PART_SIZE)
REF_B = _slot(REF_PART_SIZE)
# 2.0 and 3.0, read at run time: math.pow(x, TWO) is libm's pow as CPython's x ** 2 is (a constant 2.0 would
# be folded to x * x, which differs in the last bit on ~0.1 % of inputs)
TWO = _slot()
THREE = _slot()

LAW_SIZE = _slot.size

METHOD_ADAPTIVE, METHOD_NON_ADAPTIVE, METHOD_PD = 0, 1, 2
TRAJ_PAPER, TRAJ_HOVER, TRAJ_CIRCLE, TRAJ_FIGURE_EIGHT = 0, 1, 2, 3

# How a law step ended (END_NONE: a command); the simulated flight adds its own codes
END_NONE = 0
END_OUT_OF_BOUNDS = 3  # detail: axis, value
END_NON_FINITE_COMMAND = 4  # detail: the force
END_NORMALIZE = 5  # the thrust direction could not be normalised (a NaN in the law)
END_OVERFLOW = 6  # x ** 2 overflowed in the law (the norm robust form)
