"""Handing the vehicle back: streaming has stopped (ArduPilot applies SET_ATTITUDE_TARGET in
GUIDED too, so streaming on would take the vehicle back from its hold), then hold or land,
confirmed from the vehicle's ACK or heartbeat with the autopilot's fallback (ArduPilot: LAND when
GUIDED is refused), for a landing wait for landed and disarmed, and the parameters we changed
restored. Also the failsafe's action, and the disarm of a vehicle armed for a flight that never
took off."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.autopilot import Autopilot
from offboard.link.commands import Command
from offboard.link.link import Link
from offboard.runner.journal import Journal
from offboard.runner.monitor import FaultFound
from offboard.runner.outcome import Abort, Fault, FaultReport, Outcome
from offboard.runner.params import ChangedParams
from offboard.runner.phases import Phase
from offboard.runner.readiness import on_ground
from offboard.runner.settings import EndAction, FailsafeAction, RunnerSettings

HANDOVER_CONFIRM_S = 3.0
LANDED_DISARM_AFTER_S = 5.0  # landed but still armed this long: disarm
POLL_S = 0.05
BEST_EFFORT_POLL_S = 0.2  # a lost link: give the best-effort command a moment on the wire
# a failsafe disarms only a vehicle both the autopilot and the estimate put on the ground: an
# autopilot's land detector lags a take-off by a fraction of a second, and a vehicle already
# lifting must be held, not dropped; this much above the take-off point it is lifting
GROUND_DISARM_MAX_HEIGHT_M = 0.15


@dataclass(frozen=True)
class ModeCommand:
    """A mode commanded by the failsafe, and its command (to confirm it)."""

    mode: int
    cmd: Command


class Handover:
    def __init__(
        self,
        link: Link,
        autopilot: Autopilot,
        settings: RunnerSettings,
        journal: Journal,
        interrupted: Callable[[], bool],
        changed_params: ChangedParams,
    ):
        self.link = link
        self.autopilot = autopilot
        self.s = settings
        self.journal = journal
        self.interrupted = interrupted
        self.changed_params = changed_params
        self.disarm_sent: Command | None = None  # a failsafe on the ground disarmed the vehicle

    # -- the end of a flight ------------------------------------------------------------------
    def end_of_flight(self) -> tuple[Outcome, str]:
        """The flight is over: hold or land (runner.end_action)."""
        ap, link = self.autopilot, self.link
        mode = ap.land_mode if self.s.end_action is EndAction.LAND else ap.hold_mode
        cmd = link.commands.set_mode(mode)
        self.journal.log("handover", f"flight complete; stopped streaming, sent {ap.mode_name(mode)}")
        confirmed = self.confirm_mode(mode, cmd)
        if not confirmed:
            self.changed_params.restore()
            return Outcome.FAILSAFE, f"flight complete, but the vehicle did not confirm {ap.mode_name(mode)}"
        final_mode = link.connection.vehicle.custom_mode if link.connection.vehicle else mode
        landing = self.s.end_action is EndAction.LAND or ap.same_mode(final_mode, ap.land_mode)
        if landing and not self.wait_landed():
            self.changed_params.restore()
            return Outcome.FAILSAFE, f"flight complete, but landing not confirmed within {self.s.land_timeout_s:g} s"
        self.changed_params.restore()
        return Outcome.COMPLETED, "flight complete"

    def confirm_mode(self, mode: int, cmd: Command) -> bool:
        """Wait (streaming nothing) until the vehicle reports `mode`; falls back where one exists."""
        ap, link = self.autopilot, self.link
        t0 = self.journal.clock()

        def shows() -> bool:
            hb = link.connection.vehicle
            return hb is not None and hb.rx_s > t0 and ap.same_mode(hb.custom_mode, mode)

        link.wait_for(lambda: cmd.done or shows(), HANDOVER_CONFIRM_S)
        if cmd.accepted or shows():
            self.journal.log("handover", f"vehicle in {ap.mode_name(mode)}")
            return True
        fallback = ap.fallback_hold_mode() if mode == ap.hold_mode else None
        if fallback is not None:
            self.journal.log(
                "handover", f"{ap.mode_name(mode)} refused ({cmd.describe()}); trying {ap.mode_name(fallback)}"
            )
            return self.confirm_mode(fallback, link.commands.set_mode(fallback))
        self.journal.log("handover", f"{ap.mode_name(mode)} not confirmed ({cmd.describe()})")
        return False

    def wait_landed(self) -> bool:
        link, clock = self.link, self.journal.clock
        t0 = clock()
        landed_at: float | None = None
        disarm_sent = False
        while clock() - t0 < self.s.land_timeout_s:
            link.poll(POLL_S)
            if self.interrupted():
                self.journal.log("handover", "interrupted while landing; the vehicle keeps landing on its own")
                return False
            hb = link.connection.vehicle
            armed = hb is not None and hb.armed
            landed = link.telemetry.status.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
            if landed and not armed:
                self.journal.log("handover", f"landed and disarmed ({clock() - t0:.1f} s)")
                return True
            if landed and landed_at is None:
                landed_at = clock()
            if (
                landed
                and armed
                and not disarm_sent
                and landed_at is not None
                and clock() - landed_at > LANDED_DISARM_AFTER_S
            ):
                link.commands.arm(False)
                disarm_sent = True
                self.journal.log("handover", "landed but still armed after 5 s: disarm sent")
        return False

    # -- failsafes and aborts -----------------------------------------------------------------
    def act_on_fault(
        self,
        found: FaultFound,
        phase: Phase,
        detected_mono_s: float,
        engaged: bool,
        ours_on_ground: bool,
        height_above_takeoff_m: float | None = None,
    ) -> tuple[FaultReport, ModeCommand | None]:
        """Streaming has stopped; the failsafe action at once: (its report, the mode commanded).

        Not engaged: nothing to hand over (a vehicle we armed on the ground is disarmed). The
        vehicle left offboard, or failsafe_action = stop_streaming: nothing is commanded. Else
        hold or land, best effort when the link is lost."""
        j, ap = self.journal, self.autopilot
        sent: ModeCommand | None = None
        if not engaged:
            action = "stopped streaming (not engaged)"
            hb = self.link.connection.vehicle
            if ours_on_ground and hb is not None and hb.armed:
                self.link.commands.arm(False)
                action += "; disarm sent"
        elif (
            ours_on_ground and found.fault is not Fault.LEFT_OFFBOARD and self._armed_on_ground(height_above_takeoff_m)
        ):
            self.disarm_sent = self.link.commands.arm(False)
            action = "stopped streaming; still on the ground: disarm sent"
        elif found.fault is Fault.LEFT_OFFBOARD or (
            self.s.failsafe_action is FailsafeAction.STOP_STREAMING and found.fault is not Fault.FLEET
        ):
            action = "stopped streaming"
            if found.fault is not Fault.LEFT_OFFBOARD:
                action += f" ({ap.name}'s own offboard-loss failsafe acts)"
        else:
            land = self.s.failsafe_action is FailsafeAction.LAND and found.fault is not Fault.FLEET  # a peer's: hold
            mode = ap.land_mode if land else ap.hold_mode
            sent = ModeCommand(mode, self.link.commands.set_mode(mode))
            best_effort = " (best effort)" if found.fault is Fault.LOST_HEARTBEAT else ""
            action = f"stopped streaming, sent {ap.mode_name(mode)}{best_effort}"
        last_good = j.rel(found.last_good_mono_s) if found.last_good_mono_s is not None else None
        report = FaultReport(
            found.fault, found.detail, phase.value, j.rel(detected_mono_s), action, j.rel(j.clock()), last_good
        )
        text = f"{found.fault.value} during {phase.value}: {found.detail} -> {action}"
        if engaged:
            text += f" ({1e3 * report.latency_s:.1f} ms after detection)"
        j.log("failsafe", text)
        return report, sent

    def confirm_failsafe(self, report: FaultReport, sent: ModeCommand | None) -> None:
        """After the failsafe action: the mode confirmed (not over a lost link), parameters restored."""
        if self.disarm_sent is not None:
            report.confirmed = self._confirm_disarmed(self.disarm_sent)
        elif sent is not None and report.fault is not Fault.LOST_HEARTBEAT:
            report.confirmed = self.confirm_mode(sent.mode, sent.cmd)
        elif sent is not None:
            self.link.poll(BEST_EFFORT_POLL_S)
        self.changed_params.restore()

    def _armed_on_ground(self, height_above_takeoff_m: float | None) -> bool:
        """We armed it and it is on the ground: the autopilot says landed, and our estimate (when
        there is one) has it within GROUND_DISARM_MAX_HEIGHT_M of the take-off point."""
        low = height_above_takeoff_m is None or height_above_takeoff_m < GROUND_DISARM_MAX_HEIGHT_M
        return low and on_ground(self.link)

    def _confirm_disarmed(self, cmd: Command) -> bool:
        """The disarm of a failsafe on the ground, confirmed by its ACK or the heartbeat."""
        link, t0 = self.link, self.journal.clock()

        def disarmed() -> bool:
            hb = link.connection.vehicle
            return hb is not None and hb.rx_s > t0 and not hb.armed

        link.wait_for(lambda: cmd.accepted or disarmed(), HANDOVER_CONFIRM_S)
        ok = cmd.accepted or disarmed()
        text = "vehicle disarmed on the ground" if ok else f"disarm not confirmed ({cmd.describe()})"
        self.journal.log("handover", text)
        return ok

    def after_abort(self, fault_handled: bool, ours_on_ground: bool) -> None:
        """After an abort outside a failsafe: a vehicle we armed on the ground is disarmed (the
        runner restores the parameters)."""
        link, hb = self.link, self.link.connection.vehicle
        usable = link.connection.is_open and not link.connection.dead
        if not fault_handled and ours_on_ground and hb is not None and hb.armed and usable:
            link.commands.arm(False)
            link.poll(BEST_EFFORT_POLL_S)
            self.journal.log("abort", "disarm sent (the vehicle was armed for this flight and never took off)")


def failsafe_abort(report: FaultReport, engaged: bool) -> Abort:
    """How a failsafe ends the run."""
    outcomes = {Fault.INTERRUPTED: Outcome.INTERRUPTED, Fault.INTERNAL_ERROR: Outcome.INTERNAL_ERROR}
    outcome = outcomes.get(report.fault, Outcome.FAILSAFE)
    words = report.fault.value.replace("_", " ")
    if not engaged:
        return Abort(outcome, f"{words} before the flight: {report.detail}")
    return Abort(outcome, f"failsafe: {words}: {report.detail}; {report.action}")
