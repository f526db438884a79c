"""The estimator reset that follows every take-off of a PX4 vehicle, as the simulated PX4 makes it.

Real EKF2 resets its states right after lift-off (in-flight yaw alignment, a change of height
source): on PX4 SIH 3 s after the vehicle leaves the ground ODOMETRY.reset_counter counts up by one
and the estimate steps (recorded: 0.1 to 5 mm in position, 1 to 6 degrees in yaw; the runner must
follow it, offboard/runner/readiness.py). Here the estimate's position steps by `jump_enu_m` for
good `after_s` after the first lift-off since start, and the counter counts it. The yaw step is
not imitated: this vehicle's inner loop flies the true attitude, so a step in the reported yaw
alone would not be the physics of a real one (whose attitude loop flies its estimate).
"""

from __future__ import annotations

from dataclasses import dataclass

from offboard.control.linalg import Vec3

ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TakeoffResetParams:
    after_s: float = 3.0  # after lift-off, s
    jump_enu_m: Vec3 = (0.003, -0.004, 0.0)  # 5 mm, the larger of the recorded steps


class TakeoffReset:
    """The reset as a function of simulated time (pure but for remembering the lift-off); with no
    params (an autopilot that shows none, or switched off) it never happens."""

    def __init__(self, params: TakeoffResetParams | None):
        self.p = params
        self.airborne_at_s: float | None = None

    def on_airborne(self, t_s: float) -> None:
        if self.airborne_at_s is None:
            self.airborne_at_s = t_s

    def count(self, t_s: float) -> int:
        """How many resets the counter shows (0 or 1)."""
        p, t0 = self.p, self.airborne_at_s
        return int(p is not None and t0 is not None and t_s >= t0 + p.after_s)

    def offset_enu_m(self, t_s: float) -> Vec3:
        """Estimate minus truth because of the reset."""
        return self.p.jump_enu_m if self.p is not None and self.count(t_s) else ZERO3
