"""The link to one vehicle: the transport, the command and parameter clients and the telemetry,
composed as MAVSDK composes its SystemImpl (connection, MavlinkCommandSender,
MavlinkParameterClient, telemetry), and driven by one non-blocking `poll`.

    link.connection  transport: open/close, send, tlog, heartbeats, counters, liveness
    link.commands    COMMAND_LONG with ACK and retry, serialised per command id
    link.params      parameters: read, set with echo
    link.telemetry   the vehicle's state snapshot (ENU/FLU) and status
    link.health      whether the vehicle can arm (its pre-arm checks, its estimator) and its resets
    link.clock_sync  the vehicle's clock against ours (TIMESYNC), once sync_clock() is called

A caller keeps streaming setpoints while a command or a parameter request is in flight: `poll`
advances them. The blocking helpers (`wait_for`, `command_blocking`, `param_blocking`) are for the
set-up phase, before any setpoint is streamed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.autopilot import Autopilot, HeartbeatInfo
from offboard.link.commands import Command, CommandClient, CommandResult
from offboard.link.connection import Connection
from offboard.link.endpoint import Endpoint
from offboard.link.gcs_forward import GcsForward, refusal
from offboard.link.health import MESSAGE_TYPES as HEALTH_MESSAGE_TYPES
from offboard.link.health import Health
from offboard.link.params import ParamClient, ParamOutcome, ParamResult
from offboard.link.telemetry import MESSAGE_TYPES, Telemetry
from offboard.link.timesync import ClockSync


class Link:
    """A MAVLink 2 link to one vehicle (the first autopilot heartbeat fixes its sysid)."""

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        signing_key: bytes | None = None,
        tlog_path: Path | str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.connection = Connection(endpoint, signing_key=signing_key, tlog_path=tlog_path, clock=clock)
        self.commands = CommandClient(self.connection)
        self.params = ParamClient(self.connection)
        self.telemetry = Telemetry()
        self.connection.subscribe(self.telemetry.handle, *MESSAGE_TYPES)
        self.health = Health()  # readiness to arm, estimator resets
        self.connection.subscribe(self.health.handle, *HEALTH_MESSAGE_TYPES)
        # the vehicle's clock against ours (offboard.link.timesync), once sync_clock() starts it
        self.clock_sync = ClockSync()
        self._clock_sync_on = False
        self.connection.subscribe(lambda msg, rx_s: self.clock_sync.handle(msg.tc1, msg.ts1, rx_s), "TIMESYNC")
        self._autopilot: Autopilot | None = None
        self.gcs: GcsForward | None = None  # the flight forwarded to a ground station (`--gcs`)

    @property
    def autopilot(self) -> Autopilot | None:
        """The identified autopilot (None until the caller identifies it from the heartbeat)."""
        return self._autopilot

    @autopilot.setter
    def autopilot(self, ap: Autopilot | None) -> None:
        self._autopilot = self.commands.autopilot = self.params.autopilot = ap

    def open(self, timeout_s: float = 10.0) -> None:
        """Open the port (TCP: connect, retrying until timeout_s). Raises LinkError."""
        self.connection.open(timeout_s)

    def close(self) -> None:
        self.commands.end_all(CommandResult.LINK_LOST)
        self.params.end_all(ParamOutcome.LINK_LOST)
        self.connection.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def poll(self, timeout_s: float = 0.0) -> int:
        """Wait up to timeout_s for data, then handle everything that has arrived; advance command
        and parameter retries and our heartbeat. Returns the number of messages handled."""
        n = self.connection.receive(timeout_s)
        if self.gcs is not None:
            self._from_gcs()
        now = self.connection.clock()
        self.commands.tick(now)
        self.params.tick(now)
        self.connection.send_heartbeat_if_due(now)
        if self._clock_sync_on and self.connection.target_system and self.connection.is_open:
            ts1 = self.clock_sync.request_due(now)
            if ts1 is not None:
                self.connection.send(mav.MAVLink_timesync_message(0, ts1))
        return n

    def sync_clock(self) -> None:
        """From now on ask the vehicle's clock with TIMESYNC (offboard.link.timesync), from `poll`,
        once the vehicle is known."""
        self._clock_sync_on = True

    def forward_to(self, gcs: GcsForward) -> None:
        """From now on every message from the vehicle also goes to `gcs`, and what the GCS sends
        goes to the vehicle by the forward's rule (offboard.link.gcs_forward), in `poll`."""
        self.gcs = gcs
        self.connection.on_received = gcs.from_vehicle

    def _from_gcs(self) -> None:
        """The GCS's messages since the last poll: forwarded to the vehicle as the GCS sent them, or
        refused (counted by reason, noted once in the journal)."""
        gcs, conn = self.gcs, self.connection
        assert gcs is not None
        hb = conn.vehicle
        signed = conn.signing_key is not None
        for msg in gcs.take_from_gcs():
            reason = refusal(msg, hb.autopilot if hb is not None else None, signed)
            if reason:
                gcs.counters[f"refused:{reason}"] += 1
                gcs.note_once(f"refused:{reason}", f"gcs: not forwarded to the vehicle: {msg.get_type()} ({reason})")
            elif conn.is_open:
                conn.write(bytes(msg.get_msgbuf()))
                gcs.counters["to_vehicle"] += 1
        if conn.on_note is not None:
            for text in gcs.take_notes():
                conn.on_note(text)

    def wait_for(
        self,
        predicate: Callable[[], bool],
        timeout_s: float,
        tick: Callable[[], None] | None = None,
        step_s: float = 0.02,
    ) -> bool:
        """Poll until predicate() holds or timeout_s passes; `tick` runs every iteration."""
        clock = self.connection.clock
        deadline = clock() + timeout_s
        while True:
            if predicate():
                return True
            now = clock()
            if now >= deadline:
                return False
            self.poll(min(step_s, deadline - now))
            if tick is not None:
                tick()

    def wait_heartbeat(self, timeout_s: float) -> HeartbeatInfo | None:
        self.connection.send_heartbeat_if_due()
        self.wait_for(lambda: self.connection.vehicle is not None, timeout_s)
        return self.connection.vehicle

    def command_blocking(
        self, command: int, params: Sequence[float] = (), name: str | None = None, timeout_s: float = 3.0, **kw
    ) -> Command:
        cmd = self.commands.send(command, params, name, **kw)
        self.wait_for(lambda: cmd.done, timeout_s)
        self.commands.give_up(cmd)
        return cmd

    def param_blocking(
        self, name: str, value: float | None = None, param_type: int = mav.MAV_PARAM_TYPE_REAL32, timeout_s: float = 3.0
    ) -> ParamResult:
        req = self.params.read(name) if value is None else self.params.set(name, value, param_type)
        self.wait_for(lambda: req.done, timeout_s)
        return self.params.settle(req)
