"""Engaging: the arming / mode commands in the autopilot's order, one at a time, each confirmed
by its COMMAND_ACK (or, when no ACK comes, by the heartbeat). A step the vehicle temporarily
rejects is sent again after the command's retry interval, up to ENGAGE_TEMP_REJECT_RETRIES
times; any other refusal ends the flight with the vehicle's own words."""

from __future__ import annotations

import math
from enum import Enum

from offboard.link.autopilot import Autopilot
from offboard.link.commands import Command, CommandResult
from offboard.link.link import Link
from offboard.runner.journal import Journal
from offboard.runner.outcome import Abort, Outcome
from offboard.runner.plan import EngageStep

ENGAGE_TEMP_REJECT_RETRIES = 3


class Answer(Enum):
    CONFIRMED = "confirmed"  # the last step is confirmed: the vehicle flies our setpoints
    RETRY = "retry"  # the last step was temporarily rejected: the flight is called off until resent


class Engage:
    """`step(now)` while engaging, `check(now)` once the last step was sent."""

    def __init__(
        self,
        link: Link,
        autopilot: Autopilot,
        steps: tuple[EngageStep, ...],
        journal: Journal,
        takeoff_alt_m: float = 0.0,
    ):
        self.link = link
        self.takeoff_alt_m = takeoff_alt_m  # a TAKEOFF step's altitude above home
        self.autopilot = autopilot
        self.journal = journal
        self.pending: list[EngageStep] = list(steps)
        self.armed_by_us = False
        self.arm_confirmed = False  # our ARM was accepted (or the heartbeat shows it armed)
        self.confirmed_s: float | None = None  # ACK time of the last step (monotonic)
        self.attempts = 0  # of the last step's command, once confirmed
        self._cmd: Command | None = None
        self._step: EngageStep | None = None
        self._temp_rejects = 0
        self._retry_at_s = -math.inf

    def step(self, now: float) -> bool:
        """Advance the steps; True when the last one was just sent (the flight starts now)."""
        if self._cmd is not None:
            if not self._cmd.done:
                return False
            self._resolve(self._cmd, now)
        if now < self._retry_at_s:
            return False
        step = self.pending.pop(0)
        self._cmd = self._submit(step)
        self.journal.log("engage", f"sent {self._cmd.name}")
        return not self.pending

    def check(self, now: float) -> Answer | None:
        """The last step's answer, once it has come (None before and after)."""
        cmd = self._cmd
        if cmd is None or not cmd.done:
            return None
        self._resolve(cmd, now)  # raises Abort when refused
        if self.pending:
            return Answer.RETRY
        self.confirmed_s = cmd.ack_s if cmd.ack_s is not None else now
        self.attempts = cmd.attempts
        return Answer.CONFIRMED

    def _submit(self, step: EngageStep) -> Command:
        self._step = step
        if step is EngageStep.ARM:
            self.armed_by_us = True
            return self.link.commands.arm(True)
        if step is EngageStep.TAKEOFF:
            return self.link.commands.takeoff(self.takeoff_alt_m)
        return self.link.commands.set_mode(self.autopilot.offboard_mode)

    def _taken(self, step: EngageStep) -> bool:
        """The heartbeat shows the step done."""
        hb = self.link.connection.vehicle
        if hb is None:
            return False
        if step is EngageStep.TAKEOFF:
            return False  # no heartbeat field shows a take-off: only its ACK confirms it
        return hb.armed if step is EngageStep.ARM else self.autopilot.is_offboard(hb.custom_mode)

    def _resolve(self, cmd: Command, now: float) -> None:
        """A finished command: confirmed, to be retried, or the flight is refused (Abort)."""
        step = self._step
        assert step is not None
        self._cmd = None
        if step is EngageStep.ARM and (cmd.accepted or (cmd.timed_out and self._taken(step))):
            self.arm_confirmed = True
        if cmd.accepted:
            ack_ms = 1e3 * ((cmd.ack_s if cmd.ack_s is not None else now) - cmd.first_sent_s)
            self.journal.log("engage", f"{cmd.name} accepted ({ack_ms:.0f} ms, attempt {cmd.attempts})")
            return
        if cmd.timed_out and self._taken(step):
            self.journal.log("engage", f"{cmd.name}: no ACK, confirmed by the heartbeat")
            return
        if cmd.result is CommandResult.TEMPORARILY_REJECTED and self._temp_rejects < ENGAGE_TEMP_REJECT_RETRIES:
            self._temp_rejects += 1
            self.journal.log("engage", f"{cmd.name} temporarily rejected{self._vehicle_says(cmd)}; retrying")
            self.pending.insert(0, step)
            self._retry_at_s = now + cmd.retry_s
            return
        what = {EngageStep.ARM: "arm", EngageStep.TAKEOFF: f"take off to {self.takeoff_alt_m:g} m"}.get(
            step, f"switch to {self.autopilot.offboard_name}"
        )
        hint = self.link.connection.signing_hint() if cmd.timed_out else ""
        raise Abort(Outcome.REFUSED, f"vehicle refused to {what}: {cmd.describe()}{self._vehicle_says(cmd)}{hint}")

    def _vehicle_says(self, cmd: Command) -> str:
        """The vehicle's newest STATUSTEXT since the command was sent (its reason for a refusal)."""
        texts = self.link.telemetry.recent_text(cmd.first_sent_s - 0.05)
        return f' ({self.autopilot.name}: "{texts[-1]}")' if texts else ""
