"""Waiting for the autopilot's own take-off (the position baseline on ArduPilot, landed start).

ArduPilot's GUIDED flies MAV_CMD_NAV_TAKEOFF in its take-off sub-mode, the only one that clears
`land_complete` on the ground (takeoff.cpp `_AutoTakeoff::run`). Any position target switches the
sub-mode (mode_guided.cpp `set_destination_posvelaccel` -> `posvelaccel_control_start`), and
`pos_control_run` / `posvelaccel_control_run` do nothing but `make_safe_ground_handling()` while
`is_disarmed_or_landed()`: a target sent before the vehicle is off the ground keeps it there, at
ground idle, until DISARM_DELAY disarms it (what the real ArduCopter SITL did). So once the
TAKEOFF is sent the runner streams nothing (no hold target either) until ArduPilot's take-off is
complete and the vehicle is there:

    EXTENDED_SYS_STATE's landed state is IN_AIR (GCS_MAVLINK_Copter::landed_state(): ON_GROUND
    while land_complete, TAKEOFF while is_taking_off(), i.e. the take-off sub-mode before
    `takeoff_complete`, which ModeGuided::takeoff_run sets once auto_takeoff.complete: its target
    within the stopping distance of the altitude and its climb rate below a tenth of the maximum);
    without a landed state, armed; and the estimate within TAKEOFF_TOLERANCE_M of the take-off
    altitude above the take-off point, climbing or sinking slower than TAKEOFF_SPEED_M_S,

and then starts the flight's transfer (and settle) from where the vehicle is (a vehicle still
climbing at 2.5 m/s would overshoot a transfer that starts at rest). ArduPilot holds the altitude on its own
once its take-off is complete (takeoff_run keeps flying auto_takeoff to it). Not there within
`takeoff_timeout_s(alt)` is the TAKEOFF_TIMEOUT fault: the failsafe's action (on the ground:
disarm; in the air: the hold). The monitor's faults (stale telemetry, heartbeat, leaving GUIDED or
disarmed) are checked as in every other cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.link import Link
from offboard.link.telemetry import VehicleState
from offboard.runner.journal import Journal
from offboard.runner.monitor import FaultFound
from offboard.runner.outcome import Fault

TAKEOFF_TOLERANCE_M = 0.2  # ArduPilot completes its take-off with the target within ~1 cm of it
TAKEOFF_SPEED_M_S = 0.25  # ArduPilot's completion: the target's climb rate below WPNAV_SPEED_UP / 10
# on the ground before it lifts: spool-up (MOT_SPOOL_TIME 0.5 s) and the throttle ramp (TKOFF_SLEW_TIME
# 2 s); the real ArduCopter SITL took 3.3 to 4.0 s there and 6.9 to 7.1 s in all to 3 m
TAKEOFF_BASE_S = 10.0
TAKEOFF_MIN_CLIMB_M_S = 0.5  # a fifth of ArduPilot's default climb (WPNAV_SPEED_UP 2.5 m/s)
TAKEOFF_NOTE_EVERY_S = 1.0


def takeoff_timeout_s(alt_m: float) -> float:
    """How long the take-off may take to `alt_m` above the take-off point."""
    return TAKEOFF_BASE_S + max(0.0, alt_m) / TAKEOFF_MIN_CLIMB_M_S


def landed_state_name(landed_state: int | None) -> str:
    """MAV_LANDED_STATE without its prefix ("not reported" for None or UNDEFINED)."""
    if not landed_state:
        return "landed state not reported"
    entry = mav.enums["MAV_LANDED_STATE"].get(landed_state)
    return entry.name.removeprefix("MAV_LANDED_STATE_") if entry is not None else str(landed_state)


@dataclass(frozen=True)
class TakeoffView:
    """What one cycle sees of the take-off: the height above the take-off point (m) and the vertical
    speed (m/s, up) of the estimate, EXTENDED_SYS_STATE's landed state (None / 0: not reported), armed."""

    height_m: float
    climb_m_s: float
    landed_state: int | None
    armed: bool

    @property
    def complete(self) -> bool:
        """The autopilot says its take-off is over: IN_AIR (not reported: armed)."""
        return self.landed_state == mav.MAV_LANDED_STATE_IN_AIR if self.landed_state else self.armed

    def describe(self, alt_m: float) -> str:
        armed = "armed" if self.armed else "disarmed"
        return (
            f"z {self.height_m:.2f} m of {alt_m:.2f} m, climbing {self.climb_m_s:.2f} m/s "
            f"({landed_state_name(self.landed_state)}, {armed})"
        )


class TakeoffWait:
    """`check(now, view)` every cycle from the TAKEOFF's sending: (up, fault). Up once the vehicle
    is off the ground near the take-off altitude; a TAKEOFF_TIMEOUT fault after the timeout;
    meanwhile a progress line every TAKEOFF_NOTE_EVERY_S (and nothing is sent)."""

    def __init__(self, autopilot_name: str, alt_m: float, journal: Journal, started_s: float):
        self.name = autopilot_name
        self.alt_m = alt_m
        self.journal = journal
        self.started_s = started_s
        self.timeout_s = takeoff_timeout_s(alt_m)
        self._next_note_s = started_s

    def intro(self) -> str:
        return (
            f"nothing streamed until {self.name}'s own take-off is complete (IN_AIR) within "
            f"{TAKEOFF_TOLERANCE_M:g} m of {self.alt_m:.2f} m (a position target now would keep the vehicle "
            f"on the ground), up to {self.timeout_s:g} s"
        )

    def up(self, view: TakeoffView) -> bool:
        near = abs(view.height_m - self.alt_m) <= TAKEOFF_TOLERANCE_M and abs(view.climb_m_s) <= TAKEOFF_SPEED_M_S
        return view.complete and near

    def check(self, now: float, view: TakeoffView) -> tuple[bool, FaultFound | None]:
        waited = now - self.started_s
        if self.up(view):
            self.journal.log("takeoff", f"{self.name}'s take-off is up ({waited:.1f} s): {view.describe(self.alt_m)}")
            return True, None
        if waited > self.timeout_s:
            detail = (
                f"{self.name}'s take-off did not reach {self.alt_m:.2f} m within {self.timeout_s:g} s: "
                f"{view.describe(self.alt_m)}"
            )
            return False, FaultFound(Fault.TAKEOFF_TIMEOUT, detail)
        if now >= self._next_note_s:
            self._next_note_s = now + TAKEOFF_NOTE_EVERY_S
            self.journal.log("takeoff", f"waiting for {self.name}'s take-off: {view.describe(self.alt_m)}")
        return False, None


class AutopilotTakeoff:
    """The take-off phase of one flight: `begin(now)` when the TAKEOFF is sent (a new wait, also
    after a TAKEOFF sent again), then `up(now, height_m, state, accepted)` every cycle: (up, fault),
    from the link's newest landed state and heartbeat; nothing is judged before the TAKEOFF's ACK
    (`accepted`; its own timeout is the engage's refusal), the wait's clock runs from the sending."""

    def __init__(self, link: Link, autopilot_name: str, alt_m: float, journal: Journal):
        self.link, self.name, self.alt_m, self.journal = link, autopilot_name, alt_m, journal
        self.wait: TakeoffWait | None = None

    def begin(self, now: float) -> None:
        self.wait = TakeoffWait(self.name, self.alt_m, self.journal, now)
        self.journal.log("takeoff", self.wait.intro())

    def up(self, now: float, height_m: float, state: VehicleState, accepted: bool) -> tuple[bool, FaultFound | None]:
        assert self.wait is not None, "begin() first"
        if not accepted:
            return False, None
        hb = self.link.connection.vehicle
        armed = hb is not None and hb.armed
        view = TakeoffView(height_m, state.vel_enu_m_s[2], self.link.telemetry.status.landed_state, armed)
        return self.wait.check(now, view)
