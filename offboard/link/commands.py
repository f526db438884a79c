"""COMMAND_LONG with COMMAND_ACK and retry, one command of each id in flight at a time.

A COMMAND_ACK names only the command id, not the request it answers, so two commands of the same
id in flight at once (two SET_MESSAGE_INTERVAL for different streams) cannot be told apart: one
lost ACK would put an accept or a refusal on the wrong request. As MAVSDK's command sender does,
commands of the same id are therefore serialised: a command waits until the one before it of its
id has its answer (or has run out of attempts), and only then goes out. Different ids overlap.

A command that supersedes (a new mode request replaces an older one, as a failsafe's hold replaces
the engage's OFFBOARD) goes out at once: it drops the waiting commands of its id and ends the one in
flight as SUPERSEDED. An ACK that arrives while the old one's answer could still be on its way (its
current attempt's retry period) may answer either, so it is credited to neither: the new command is
resent after its own retry period and the answer to that is its own. Sending at once matters more
than the first answer: the vehicle acts on the command, not on our bookkeeping.

Nothing blocks: the link's poll loop calls `tick(now)` to send, resend and time out.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.autopilot import Autopilot
from offboard.link.connection import Connection
from offboard.link.mavlink_extras import ARM_DISARM_FORCE_MAGIC, MAV_RESULT_CANCELLED

IN_PROGRESS_PATIENCE = 5.0  # an IN_PROGRESS command times out after this many retry periods of silence


class CommandResult(Enum):
    """How a command ended: the vehicle's MAV_RESULT, or one of ours (no answer)."""

    ACCEPTED = mav.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mav.MAV_RESULT_DENIED
    UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
    FAILED = mav.MAV_RESULT_FAILED
    IN_PROGRESS = mav.MAV_RESULT_IN_PROGRESS  # never final: the command waits for its real answer
    CANCELLED = MAV_RESULT_CANCELLED
    COMMAND_LONG_ONLY = mav.MAV_RESULT_COMMAND_LONG_ONLY
    COMMAND_INT_ONLY = mav.MAV_RESULT_COMMAND_INT_ONLY
    UNRECOGNISED = "unrecognised MAV_RESULT"  # an answer this dialect has no name for
    TIMED_OUT = "timed out"  # every attempt went unanswered
    LINK_LOST = "link lost"  # the connection died or was closed first
    SUPERSEDED = "superseded"  # a newer command of the same id replaced it before its answer

    @classmethod
    def of_ack(cls, mav_result: int) -> CommandResult:
        try:
            return cls(mav_result)
        except ValueError:
            return cls.UNRECOGNISED

    @property
    def is_vehicle_answer(self) -> bool:
        return isinstance(self.value, int) or self is CommandResult.UNRECOGNISED


@dataclass(eq=False)
class Command:
    """One COMMAND_LONG. `result` is None while it waits or is in flight."""

    command: int  # MAV_CMD
    params: tuple[float, ...]  # param1..7
    name: str
    retry_s: float = 0.5
    max_attempts: int = 3
    attempts: int = 0
    first_sent_s: float = 0.0
    last_sent_s: float = 0.0
    result: CommandResult | None = None
    mav_result: int | None = None  # the ACK's number, as received
    ack_s: float | None = None
    in_progress: bool = False  # the vehicle said IN_PROGRESS: wait, do not resend
    ambiguous_until_s: float = -1.0  # ACKs before this may answer the command it superseded

    @property
    def done(self) -> bool:
        return self.result is not None

    @property
    def accepted(self) -> bool:
        return self.result is CommandResult.ACCEPTED

    @property
    def refused(self) -> bool:
        """The vehicle answered, and not with ACCEPTED."""
        return self.result is not None and self.result.is_vehicle_answer and not self.accepted

    @property
    def timed_out(self) -> bool:
        return self.result is CommandResult.TIMED_OUT

    def describe(self) -> str:
        if self.result is None:
            return f"{self.name}: pending"
        if self.result is CommandResult.TIMED_OUT:
            return f"{self.name}: no COMMAND_ACK after {self.attempts} attempts"
        if self.mav_result is not None:
            return f"{self.name}: {mav_result_name(self.mav_result)}"
        return f"{self.name}: {self.result.value}"


def mav_result_name(mav_result: int) -> str:
    """pymavlink's name of a MAV_RESULT without its prefix ("TEMPORARILY_REJECTED")."""
    entry = mav.enums["MAV_RESULT"].get(mav_result)
    if entry is not None and not entry.name.endswith("_ENUM_END"):
        return entry.name.removeprefix("MAV_RESULT_")
    result = CommandResult.of_ack(mav_result)  # the values the dialect lacks (mavlink_extras)
    return str(mav_result) if result is CommandResult.UNRECOGNISED else result.name


def mav_cmd_name(command: int) -> str:
    """pymavlink's name of a MAV_CMD without its prefix ("DO_SET_MODE"), or the number."""
    entry = mav.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)


class CommandClient:
    """Sends commands to the connection's target and matches their ACKs (see the module docstring)."""

    def __init__(self, connection: Connection):
        self.connection = connection
        self.autopilot: Autopilot | None = None  # set_mode needs it (mode numbers are per autopilot)
        self._newest: dict[int, Command] = {}
        self._queues: dict[int, deque[Command]] = {}  # per id: the one in flight first, then the waiting
        connection.subscribe(self._on_ack, "COMMAND_ACK")

    def send(
        self,
        command: int,
        params: Sequence[float] = (),
        name: str | None = None,
        retry_s: float = 0.5,
        max_attempts: int = 3,
        supersede: bool = True,
    ) -> Command:
        """Queue a COMMAND_LONG; it goes out now unless one of its id is in flight. It is resent
        (confirmation + 1) every retry_s until a COMMAND_ACK arrives or max_attempts are used.
        With `supersede`, older commands of the same id give way (a new mode request replaces an
        old one)."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        cmd = Command(command, p, name or mav_cmd_name(command), retry_s, max_attempts)
        queue = self._queues.setdefault(command, deque())
        if supersede:
            for old in queue:
                if old.attempts > 0:
                    cmd.ambiguous_until_s = old.last_sent_s + old.retry_s
                old.result = CommandResult.SUPERSEDED
            queue.clear()
        self._newest[command] = cmd
        queue.append(cmd)
        if queue[0] is cmd:
            self._transmit(cmd, self.connection.clock())
        return cmd

    def newest(self, command: int) -> Command | None:
        """The most recent command of this id, whatever its state."""
        return self._newest.get(command)

    def set_message_interval(self, msg_id: int, rate_hz: float) -> Command:
        interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        return self.send(
            mav.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us), f"SET_MESSAGE_INTERVAL({msg_id})", supersede=False
        )

    def request_message(self, msg_id: int) -> Command:
        return self.send(mav.MAV_CMD_REQUEST_MESSAGE, (msg_id,), f"REQUEST_MESSAGE({msg_id})", supersede=False)

    def arm(self, arm: bool = True, force: bool = False) -> Command:
        return self.send(
            mav.MAV_CMD_COMPONENT_ARM_DISARM,
            (1.0 if arm else 0.0, ARM_DISARM_FORCE_MAGIC if force else 0.0),
            "ARM" if arm else "DISARM",
        )

    def takeoff(self, altitude_m: float) -> Command:
        """MAV_CMD_NAV_TAKEOFF to altitude_m above home (param 7; ArduPilot Copter in GUIDED)."""
        return self.send(mav.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, altitude_m), "TAKEOFF")

    def set_mode(self, custom_mode: int) -> Command:
        ap = self.autopilot
        assert ap is not None, "set_mode needs the autopilot identified"
        return self.send(
            mav.MAV_CMD_DO_SET_MODE, ap.set_mode_params(custom_mode), f"SET_MODE {ap.mode_name(custom_mode)}"
        )

    def give_up(self, cmd: Command) -> None:
        """Stop waiting for cmd's answer (it ends TIMED_OUT); the next command of its id goes out."""
        if not cmd.done:
            self._finish(cmd, CommandResult.TIMED_OUT, self.connection.clock())

    def end_all(self, result: CommandResult) -> None:
        """End every unfinished command with `result` (the link is gone)."""
        for queue in self._queues.values():
            for cmd in queue:
                cmd.result = result
            queue.clear()

    # -- the poll loop's side ------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Resend what is due, time out what has used its attempts."""
        if self.connection.dead:
            self.end_all(CommandResult.LINK_LOST)
            return
        for queue in list(self._queues.values()):
            if queue:
                self._tick_head(queue[0], now)

    def _tick_head(self, cmd: Command, now: float) -> None:
        if now - cmd.last_sent_s < cmd.retry_s:
            return
        if cmd.in_progress:
            if now - cmd.last_sent_s > IN_PROGRESS_PATIENCE * cmd.retry_s:
                self._finish(cmd, CommandResult.TIMED_OUT, now)
        elif cmd.attempts >= cmd.max_attempts:
            self._finish(cmd, CommandResult.TIMED_OUT, now)
        else:
            self._transmit(cmd, now)

    def _transmit(self, cmd: Command, now: float) -> None:
        if cmd.attempts == 0:
            cmd.first_sent_s = now
        c = self.connection
        c.send(
            c.mav.command_long_encode(
                c.target_system, c.target_component, cmd.command, min(cmd.attempts, 255), *cmd.params
            )
        )
        cmd.attempts += 1
        cmd.last_sent_s = now

    def _finish(self, cmd: Command, result: CommandResult, now: float) -> None:
        cmd.result = result
        queue = self._queues.get(cmd.command)
        if queue is None or cmd not in queue:
            return
        head = queue[0] is cmd
        queue.remove(cmd)
        if head and queue:
            self._transmit(queue[0], now)

    def _on_ack(self, msg: Any, rx: float) -> None:
        queue = self._queues.get(msg.command)
        if not queue or queue[0].attempts == 0:
            return  # nothing of this id in flight: a late or foreign answer
        if getattr(msg, "target_system", 0) not in (0, self.connection.source_system):
            return  # an ACK for someone else's command
        cmd = queue[0]
        if rx < cmd.ambiguous_until_s:
            return  # may answer the superseded command: the resend's answer will be this one's
        if msg.result == mav.MAV_RESULT_IN_PROGRESS:
            cmd.in_progress = True
            cmd.last_sent_s = rx  # keep waiting, do not resend
            return
        cmd.mav_result = msg.result
        cmd.ack_s = rx
        self._finish(cmd, CommandResult.of_ack(msg.result), rx)
