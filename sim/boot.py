"""A cold boot of the simulated autopilot (an option, off by default): for `converge_s` of
simulated time its estimate starts `offset_enu_m` off the truth and converges (exponentially,
time constant `tau_s`), with estimator resets (the remaining offset drops to RESET_KEEPS of itself
at once, and
ODOMETRY.reset_counter counts up) at `reset_at_s`; the pre-arm check fails until it has
converged, so arming is refused with the autopilot's reason and SYS_STATUS / ESTIMATOR_STATUS /
EKF_STATUS_REPORT say so. `reset_after_ready_s` / `reset_after_arming_s`: one more reset each, that
long after the boot converged / after arming, moving the estimate by `jump_enu_m` for good (an
estimator reset on the ground before take-off, or in flight, for tests).

Taken from the recorded PX4 SIH boot (runner-at-boot): its local z starts ~2.4 m off and converges
within ~2.5 s, reset_counter goes 2 -> 11 meanwhile, the pre-arm bit of SYS_STATUS's health stays
clear and ARM is TEMPORARILY_REJECTED until its checks pass; ESTIMATOR_STATUS flags go 0x400 ->
0x24 -> 0xe5 (no horizontal velocity or position yet) -> 0x3ff. ArduPilot says "PreArm: ..." in a
STATUSTEXT (every 30 s in ArduPilot; every PREARM_TEXT_EVERY_S here, so that a short boot shows it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Vec3
from sim.dynamics import PlantState
from sim.estimator_reset import TakeoffReset

ZERO3: Vec3 = (0.0, 0.0, 0.0)
PREARM_TEXT_EVERY_S = 2.0
RESET_KEEPS = 0.25
PX4_PREARM_TEXT = "Preflight Fail: height estimate not stable"
ARDUPILOT_PREARM_TEXT = "PreArm: EKF3 still initialising"
# ESTIMATOR_STATUS flags of the recorded PX4 SIH boot: converging, then converged
PX4_FLAGS_CONVERGING = 0xE5
PX4_FLAGS_GOOD = 0x3FF
EKF_FLAGS_GOOD = (
    mav.EKF_ATTITUDE
    | mav.EKF_VELOCITY_HORIZ
    | mav.EKF_VELOCITY_VERT
    | mav.EKF_POS_HORIZ_REL
    | mav.EKF_POS_HORIZ_ABS
    | mav.EKF_POS_VERT_ABS
    | mav.EKF_PRED_POS_HORIZ_REL
    | mav.EKF_PRED_POS_HORIZ_ABS
)
EKF_FLAGS_CONVERGING = mav.EKF_ATTITUDE | mav.EKF_VELOCITY_VERT | mav.EKF_POS_VERT_ABS | mav.EKF_CONST_POS_MODE


@dataclass(frozen=True)
class BootParams:
    converge_s: float = 4.0
    offset_enu_m: Vec3 = (0.3, -0.2, 4.0)
    tau_s: float = 1.5
    reset_at_s: tuple[float, ...] = (2.0,)
    reset_after_ready_s: float | None = None
    reset_after_arming_s: float | None = None
    jump_enu_m: Vec3 = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class EstimatorReport:
    """What the vehicle says about its estimate now."""

    reset_counter: int = 0
    prearm_failure: str | None = None  # the autopilot's reason, None when it can arm
    px4_flags: int = PX4_FLAGS_GOOD
    ekf_flags: int = EKF_FLAGS_GOOD


class Boot:
    """The boot's estimate error and readiness as functions of simulated time (pure)."""

    def __init__(self, params: BootParams, personality: str):
        self.p = params
        self.text = ARDUPILOT_PREARM_TEXT if personality == "ardupilot" else PX4_PREARM_TEXT
        self.periodic_text = personality == "ardupilot"
        self.armed_at_s: float | None = None
        self._last_text_s = -math.inf

    def converged(self, t_s: float) -> bool:
        return t_s >= self.p.converge_s

    def _resets_before(self, t_s: float) -> int:
        return sum(1 for r in self.p.reset_at_s if r <= t_s and r < self.p.converge_s)

    def _late_resets(self, t_s: float) -> int:
        """Resets after the boot: on the ground after it converged, and after arming."""
        n = 0
        for t0, after in (
            (self.p.converge_s, self.p.reset_after_ready_s),
            (self.armed_at_s, self.p.reset_after_arming_s),
        ):
            n += int(t0 is not None and after is not None and t_s >= t0 + after)
        return n

    def offset_enu_m(self, t_s: float) -> Vec3:
        """Estimate minus truth."""
        if self.converged(t_s):
            n, j = self._late_resets(t_s), self.p.jump_enu_m
            return (n * j[0], n * j[1], n * j[2])
        k = math.exp(-t_s / self.p.tau_s) * RESET_KEEPS ** self._resets_before(t_s)
        o = self.p.offset_enu_m
        return (o[0] * k, o[1] * k, o[2] * k)

    def report(self, t_s: float) -> EstimatorReport:
        resets = self._resets_before(t_s) + self._late_resets(t_s)
        if self.converged(t_s):
            return EstimatorReport(resets)
        return EstimatorReport(resets, self.text, PX4_FLAGS_CONVERGING, EKF_FLAGS_CONVERGING)

    def on_armed(self, t_s: float) -> None:
        if self.armed_at_s is None:
            self.armed_at_s = t_s

    def text_due(self, t_s: float) -> str | None:
        """ArduPilot's periodic pre-arm STATUSTEXT while not ready (PX4 only says it on an ARM)."""
        if not self.periodic_text or self.converged(t_s) or t_s - self._last_text_s < PREARM_TEXT_EVERY_S:
            return None
        self._last_text_s = t_s
        return self.text


def boot_report(boot: Boot | None, t_s: float, takeoff_reset: TakeoffReset | None = None) -> EstimatorReport:
    """The estimate's resets (a boot's and the one after take-off) and the pre-arm verdict (always
    ready without a boot)."""
    report = boot.report(t_s) if boot is not None else EstimatorReport()
    n = 0 if takeoff_reset is None else takeoff_reset.count(t_s)
    return report if n == 0 else replace(report, reset_counter=report.reset_counter + n)


def estimated(
    state: PlantState, boot: Boot | None, t_s: float, takeoff_reset: TakeoffReset | None = None
) -> PlantState:
    """What the vehicle's estimator reports: the true state, plus a boot's offset and the step of
    the reset after take-off."""
    if boot is None and takeoff_reset is None:
        return state
    o = boot.offset_enu_m(t_s) if boot is not None else ZERO3
    r = takeoff_reset.offset_enu_m(t_s) if takeoff_reset is not None else ZERO3
    if o == ZERO3 and r == ZERO3:
        return state
    p = state.pos_enu_m
    return replace(state, pos_enu_m=(p[0] + o[0] + r[0], p[1] + o[1] + r[1], p[2] + o[2] + r[2]))
