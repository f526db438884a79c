"""Cold-boot readiness and anchoring: the runner may start at the same moment as the autopilot.

1. `wait_ready` (blocking, after set-up, before the plan): requests the messages the vehicle
   reports its readiness in (PX4: SYS_STATUS, ESTIMATOR_STATUS; ArduPilot: SYS_STATUS,
   EKF_STATUS_REPORT), then waits until `link.health` says it can arm, logging what it waits for
   when that changes and every READY_NOTE_EVERY_S; after runner.ready_timeout_s it gives up
   (refused, exit 4) with the vehicle's own reason. A vehicle already armed is not waited for.
2. `Anchoring` (every streaming cycle): the take-off point is the estimate when the ARM is
   confirmed with the vehicle still on the ground (the plan's origin is re-taken there), and an
   estimator reset before take-off re-takes it again. A reset in flight is what EKF2 does right
   after every take-off (in-flight yaw alignment, a height source change; on PX4 SIH 3 s after
   lift-off, 0.1 to 5 mm and 1 to 6 degrees): the plan moves with the estimate by the reset's
   delta (FlightPlan.shifted), as PX4's flight tasks move their setpoints, so the vehicle's error
   does not jump. Only a jump larger than the barrier's slack on some axis (offboard.config.feasibility.reset_room_m:
   how much nearer a bound the reference could come and the guarantee still hold), or one whose
   size cannot be told, is a fault (Fault.ESTIMATOR_RESET) that gets the configured failsafe
   action: the estimate was that far off, so the vehicle may have been outside the guarantee.

"On the ground" is the autopilot's own view: EXTENDED_SYS_STATE's landed state when reported,
else disarmed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config.feasibility import reset_room_m
from offboard.config.types import Config
from offboard.link.autopilot import Autopilot, AutopilotKind
from offboard.link.health import Reset
from offboard.link.link import Link
from offboard.link.telemetry import Source, VehicleState
from offboard.runner.journal import Journal
from offboard.runner.monitor import FaultFound
from offboard.runner.outcome import Abort, Fault, Outcome
from offboard.runner.phases import FLYING, Phase
from offboard.runner.plan import FlightPlan, VehicleAtStart, make_plan
from offboard.runner.settings import Baseline, RunnerSettings

READY_RATE_HZ = 5.0  # SYS_STATUS and the estimator's status while waiting
READY_POLL_S = 0.1
READY_NOTE_EVERY_S = 5.0


def on_ground(link: Link) -> bool:
    """The autopilot's own view: landed state ON_GROUND (when reported), else disarmed."""
    landed = link.telemetry.status.landed_state
    if landed:  # MAV_LANDED_STATE_UNDEFINED (0) counts as not reported
        return landed == mav.MAV_LANDED_STATE_ON_GROUND
    hb = link.connection.vehicle
    return hb is not None and not hb.armed


def request_health(link: Link, ap: Autopilot) -> None:
    """Ask for the messages readiness is judged on (answers are not waited for: a refusal leaves
    the vehicle's own default rate, and the wait's timeout says what never came)."""
    link.health.jumps_count = link.telemetry.source is not Source.ODOMETRY
    link.commands.set_message_interval(mav.MAVLINK_MSG_ID_SYS_STATUS, READY_RATE_HZ)
    ardupilot = ap.kind is AutopilotKind.ARDUPILOT
    estimator = mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT if ardupilot else mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS
    link.commands.set_message_interval(estimator, READY_RATE_HZ)


def wait_ready(
    link: Link, ap: Autopilot, s: RunnerSettings, journal: Journal, signal_name: Callable[[], str | None]
) -> None:
    """Block until the vehicle can arm; raises Abort (refused after the timeout, interrupted)."""
    request_health(link, ap)
    hb = link.connection.vehicle
    if hb is not None and hb.armed:
        journal.log("ready", "vehicle already armed: not waiting for its pre-arm checks")
        return
    ardupilot = ap.kind is AutopilotKind.ARDUPILOT
    clock = journal.clock
    t0 = clock()
    last_reason: str | None = None
    next_note = t0 + READY_NOTE_EVERY_S
    while True:
        name = signal_name()
        if name is not None:
            raise Abort(Outcome.INTERRUPTED, f"{name} received before take-off")
        r = link.health.readiness(ardupilot)
        now = clock()
        if r.ready:
            journal.log("ready", f"vehicle reports it can arm ({now - t0:.1f} s)")
            return
        if now - t0 > s.ready_timeout_s:
            why = f"vehicle not ready to arm within {s.ready_timeout_s:g} s: {ap.name}: {r.reason}"
            raise Abort(Outcome.REFUSED, why)
        if r.reason != last_reason or now >= next_note:
            journal.log("ready", f"waiting for the vehicle to be ready to arm ({now - t0:.0f} s): {r.reason}")
            last_reason, next_note = r.reason, now + READY_NOTE_EVERY_S
        link.poll(READY_POLL_S)


def at_start_now(link: Link, before: VehicleAtStart) -> VehicleAtStart:
    """The vehicle as it is now (after the wait): the newest estimate, heartbeat and status."""
    st, hb, status = link.telemetry.snapshot(), link.connection.vehicle, link.telemetry.status
    if st is None or hb is None:
        return before
    landed, home = status.landed_state, status.home_enu_m
    return VehicleAtStart(st.pos_enu_m, st.yaw_enu_rad, hb.armed, hb.custom_mode, landed, home)


class Anchoring:
    """Re-takes the take-off point at arming and after a reset on the ground; follows a reset in
    flight by its delta, or finds it a fault (module docstring). `check` once per streaming cycle
    returns the new plan (or None) and a fault."""

    def __init__(self, cfg: Config, s: RunnerSettings, ap: Autopilot, at_start: VehicleAtStart, link: Link):
        self.cfg, self.s, self.ap, self.at_start, self.link = cfg, s, ap, at_start, link
        self.resets_seen = len(link.health.resets)
        self.anchored_at_arming = False
        self.room_m = reset_room_m(cfg, s.duration_s, s.rate_hz, barrier_law=s.baseline is not Baseline.POSITION)

    def check(
        self, phase: Phase, state: VehicleState, arm_confirmed: bool, journal: Journal, plan: FlightPlan
    ) -> tuple[FlightPlan | None, FaultFound | None]:
        resets = self.link.health.resets
        new = resets[self.resets_seen :]
        new_reset = new[-1] if new else None
        self.resets_seen = len(resets)
        grounded = self.at_start.landed and on_ground(self.link)
        if new and not grounded and phase in FLYING:  # each in turn: two in one cycle move the plan twice
            moved: FlightPlan | None = plan
            for reset in new:
                moved, found = self.follow(reset, plan, journal)
                if found is not None or moved is None:
                    return None, found
                plan = moved
            return moved, None
        if new_reset is not None and not grounded:  # airborne, not engaged: the start re-anchors
            journal.log("plan", f"estimator reset before engaging: {new_reset.detail}")
        why = None
        if new_reset is not None and grounded:
            why = f"estimator reset on the ground ({new_reset.detail})"
        elif arm_confirmed and not self.anchored_at_arming and grounded:
            self.anchored_at_arming = True
            why = "armed on the ground"
        if why is None:
            return None, None
        plan = self.replan(state)
        p = state.pos_enu_m
        journal.log("plan", f"{why}: take-off point re-taken at ENU ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m")
        journal.info["origin_local_enu_m"] = list(plan.origin_enu_m)
        return plan, None

    def follow(self, reset: Reset, plan: FlightPlan, journal: Journal) -> tuple[FlightPlan | None, FaultFound | None]:
        """A reset in flight: the plan moved by its delta, or a fault when the barrier's slack
        cannot absorb it (or its size is unknown)."""
        d, yaw = reset.delta_enu_m, reset.delta_yaw_rad or 0.0
        room = self.room_m
        if d is None:
            return None, FaultFound(Fault.ESTIMATOR_RESET, f"estimator reset in flight of unknown size: {reset.detail}")
        moved = f"ENU ({1e3 * d[0]:+.1f}, {1e3 * d[1]:+.1f}, {1e3 * d[2]:+.1f}) mm, yaw {math.degrees(yaw):+.1f} deg"
        too_far = [i for i in range(3) if abs(d[i]) > room[i]]
        if too_far:
            i = too_far[0]
            why = (
                f"estimator reset in flight: {reset.detail}: the estimate moved {moved}; {1e3 * abs(d[i]):.0f} mm on "
                f"{'xyz'[i]} is more than the barrier's slack there ({1e3 * room[i]:.0f} mm)"
            )
            return None, FaultFound(Fault.ESTIMATOR_RESET, why)
        journal.log("plan", f"estimator reset in flight: {reset.detail}: the estimate moved {moved}; the plan with it")
        journal.info.setdefault("estimator_resets", []).append(
            {"detail": reset.detail, "delta_enu_m": list(d), "delta_yaw_rad": yaw}
        )
        shifted = plan.shifted(d, yaw)
        journal.info["origin_local_enu_m"] = list(shifted.origin_enu_m)
        return shifted, None

    def replan(self, state: VehicleState) -> FlightPlan:
        """The plan from this state (the engage steps and pre-stream stay those of the start)."""
        v = replace(self.at_start, pos_enu_m=state.pos_enu_m, yaw_enu_rad=state.yaw_enu_rad)
        return make_plan(self.cfg, self.s, self.ap, v)
