"""The MAVLink connection: open, receive and dispatch, send (and log both ways to a .tlog),
heartbeats both ways, commands with ACK and retry, parameters with echo.

Nothing here blocks for longer than it is asked to: `poll(timeout_s)` waits on the socket with
select and then drains every message that has arrived; commands and parameter requests are
objects that the poll loop advances (retries on a timer), so a caller can keep streaming
setpoints while a command is in flight. Blocking helpers (`wait_for`, `command_blocking`, ...)
are for the set-up phase, before any setpoint is streamed.
"""

from __future__ import annotations

import errno
import math
import select
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

from offboard.link.autopilot import (
    MSG_ID_HEARTBEAT,
    Autopilot,
    HeartbeatInfo,
    heartbeat_info,
    is_autopilot_heartbeat,
)
from offboard.link.endpoint import Endpoint, Transport
from offboard.link.mav import mavutil
from offboard.link.telemetry import Telemetry

# our identity on the link: an onboard controller (MAVSDK-like ids; not 255, which GCSs use)
SOURCE_SYSTEM = 245
SOURCE_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_IN_PROGRESS = 5
RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}

MAV_CMD_NAMES = {
    176: "DO_SET_MODE",
    400: "COMPONENT_ARM_DISARM",
    511: "SET_MESSAGE_INTERVAL",
    512: "REQUEST_MESSAGE",
    21: "NAV_LAND",
    22: "NAV_TAKEOFF",
}
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
ARM_FORCE_MAGIC = 21196


class LinkError(Exception):
    """The connection cannot be opened or has failed; the message is one line for the user."""


# ---- commands ----------------------------------------------------------------------------------


@dataclass
class Command:
    """One COMMAND_LONG in flight. `result` is the final MAV_RESULT, or None while pending;
    `timed_out` when every attempt went unanswered."""

    command: int
    params: tuple[float, ...]
    name: str
    retry_s: float = 0.5
    max_attempts: int = 3
    attempts: int = 0
    first_sent_s: float = 0.0
    last_sent_s: float = 0.0
    result: int | None = None
    result_param2: int = 0
    ack_s: float | None = None
    timed_out: bool = False
    in_progress: bool = False
    superseded: bool = False

    @property
    def done(self) -> bool:
        return self.result is not None or self.timed_out

    @property
    def accepted(self) -> bool:
        return self.result == MAV_RESULT_ACCEPTED

    def describe(self) -> str:
        if self.timed_out:
            return f"{self.name}: no COMMAND_ACK after {self.attempts} attempts"
        if self.result is None:
            return f"{self.name}: pending"
        return f"{self.name}: {RESULT_NAMES.get(self.result, str(self.result))}"


@dataclass
class ParamRequest:
    """A PARAM_REQUEST_READ (want is None) or PARAM_SET (want = value) waiting for its PARAM_VALUE."""

    name: str
    want: float | None = None
    param_type: int = 9
    retry_s: float = 0.5
    max_attempts: int = 3
    attempts: int = 0
    last_sent_s: float = 0.0
    value: float | None = None
    value_type: int | None = None
    timed_out: bool = False
    mismatch: bool = False  # the echo came back with another value

    @property
    def done(self) -> bool:
        return self.timed_out or (self.value is not None and (self.want is None or not self.mismatch))

    @property
    def ok(self) -> bool:
        return self.value is not None and not self.mismatch and not self.timed_out


# ---- the link ----------------------------------------------------------------------------------


class _QuietTcp:
    """Marks a pymavlink TCP port dead on EOF instead of printing and spinning."""

    @staticmethod
    def patch(conn) -> None:
        def dead(*_a, **_k):
            conn.portdead = True

        conn.handle_eof = dead
        conn.handle_disconnect = dead


@dataclass
class LinkCounters:
    received: int = 0
    sent: int = 0
    bad_data: int = 0
    unsigned_rejected: int = 0
    signed_unchecked: int = 0  # signed messages received while we have no key
    setpoints_sent: int = 0


class Link:
    """A MAVLink 2 connection to one vehicle (the first autopilot heartbeat fixes its sysid)."""

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        signing_key: bytes | None = None,
        tlog_path=None,
        source_system: int = SOURCE_SYSTEM,
        source_component: int = SOURCE_COMPONENT,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.endpoint = endpoint
        self.signing_key = signing_key
        self.tlog_path = tlog_path
        self.source_system = source_system
        self.source_component = source_component
        self.clock = clock
        self.conn = None
        self.mav = None
        self._tlog = None
        self.autopilot: Autopilot | None = None
        self.vehicle: HeartbeatInfo | None = None  # newest heartbeat of the vehicle
        self.target_system = 0
        self.target_component = 0
        self.telemetry = Telemetry()
        self.counters = LinkCounters()
        self.commands: dict[int, Command] = {}  # the newest command of each id
        self._pending: list[Command] = []  # in the order sent; an ACK answers the oldest of its id
        self.params: dict[str, ParamRequest] = {}
        self.param_cache: dict[str, tuple[float, int]] = {}
        self.listeners: list[Callable] = []  # f(msg, rx_s) called for every vehicle message
        self._last_heartbeat_sent = -math.inf
        self.heartbeat_period_s = 1.0
        self._t0 = clock()
        self.first_byte_s: float | None = None

    # -- open / close -------------------------------------------------------------------------
    def open(self, timeout_s: float = 10.0) -> None:
        """Open the port (TCP: connect, retrying until timeout_s). Raises LinkError."""
        mu = mavutil()
        ep = self.endpoint
        kwargs = dict(source_system=self.source_system, source_component=self.source_component, autoreconnect=False)
        deadline = self.clock() + timeout_s
        last_exc: Exception | None = None
        while True:
            try:
                if ep.transport is Transport.SERIAL:
                    self.conn = mu.mavlink_connection(ep.device, baud=ep.baud, **kwargs)
                elif ep.transport is Transport.TCP_OUT:
                    self.conn = mu.mavlink_connection(ep.device, retries=0, **kwargs)
                else:
                    self.conn = mu.mavlink_connection(ep.device, **kwargs)
                break
            except OSError as exc:
                last_exc = exc
                retryable = ep.transport is Transport.TCP_OUT and getattr(exc, "errno", None) in (
                    errno.ECONNREFUSED,
                    errno.ECONNRESET,
                    errno.ETIMEDOUT,
                    errno.EHOSTUNREACH,
                    None,
                )
                if not retryable or self.clock() >= deadline:
                    hint = ""
                    if getattr(exc, "errno", None) == errno.ECONNREFUSED:
                        hint = " (nothing listening there: is the autopilot or its SITL running?)"
                    raise LinkError(f"cannot open {ep.text or ep}: {_reason(exc)}{hint}") from None
                time.sleep(min(0.25, max(0.0, deadline - self.clock())))
            except ImportError as exc:
                raise LinkError(
                    f"cannot open {ep.text or ep}: {exc.name or 'a module'} is not installed"
                    + (" (serial links need pyserial)" if ep.transport is Transport.SERIAL else "")
                ) from None
            except Exception as exc:  # pymavlink raises assorted exceptions for bad devices
                raise LinkError(f"cannot open {ep.text or ep}: {_reason(exc)}") from None
        if ep.transport is Transport.TCP_OUT:
            _QuietTcp.patch(self.conn)
        self.mav = self.conn.mav
        if self.signing_key is not None:
            self.conn.setup_signing(self.signing_key, sign_outgoing=True, allow_unsigned_callback=self._unsigned)
        if self.tlog_path is not None:
            # written here for both directions (pymavlink's own logfile misses UDP input)
            self._tlog = open(self.tlog_path, "wb")
        del last_exc

    def _unsigned(self, _mav, msg_id) -> bool:
        """With a signing key, unsigned messages are refused (and counted)."""
        self.counters.unsigned_rejected += 1
        return False

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
            self.conn = None
        if self._tlog is not None:
            try:
                self._tlog.close()
            except Exception:
                pass
            self._tlog = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def dead(self) -> bool:
        return bool(self.conn is not None and getattr(self.conn, "portdead", False))

    # -- sending ------------------------------------------------------------------------------
    def send(self, msg) -> None:
        self.write(self.pack(msg))

    def pack(self, msg) -> bytes:
        """The wire bytes of msg (sequence number, CRC, signature), as pymavlink's send does."""
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return buf

    def write(self, buf: bytes) -> None:
        """Put packed bytes on the wire and in the tlog."""
        self.conn.write(buf)
        self.counters.sent += 1
        if self._tlog is not None:
            usec = int(time.time() * 1.0e6) & ~3
            self._tlog.write(struct.pack(">Q", usec) + buf)

    def time_boot_ms(self) -> int:
        return int((self.clock() - self._t0) * 1000.0)

    def send_heartbeat_if_due(self, now_s: float | None = None) -> None:
        now_s = self.clock() if now_s is None else now_s
        if now_s - self._last_heartbeat_sent >= self.heartbeat_period_s:
            self._last_heartbeat_sent = now_s
            self.send(
                self.mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
            )

    # -- receiving ----------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> int:
        """Wait up to timeout_s for data, then handle everything that has arrived. Returns the
        number of messages handled. Also advances command/parameter retries and our heartbeat."""
        if self.conn is None:
            raise LinkError("link is closed")
        fd = getattr(self.conn, "fd", None)
        if timeout_s > 0:
            if fd is not None:
                try:
                    select.select([fd], [], [], timeout_s)
                except (OSError, ValueError):
                    time.sleep(timeout_s)
            else:
                time.sleep(timeout_s)
        n = 0
        while True:
            try:
                msg = self.conn.recv_msg()
            except OSError as exc:
                if getattr(exc, "errno", None) in (errno.EAGAIN, errno.EWOULDBLOCK):
                    break
                if getattr(exc, "errno", None) == errno.ECONNREFUSED:
                    break  # UDP: nobody listening yet at the other end
                raise LinkError(f"link {self.endpoint.text or self.endpoint} failed: {_reason(exc)}") from None
            if msg is None:
                break
            n += 1
            self._dispatch(msg)
            if n >= 10000:
                break
        now = self.clock()
        self._tick_requests(now)
        self.send_heartbeat_if_due(now)
        return n

    def _dispatch(self, msg) -> None:
        rx = self.clock()
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters.bad_data += 1
            return
        if self.first_byte_s is None:
            self.first_byte_s = rx
        self.counters.received += 1
        buf = msg.get_msgbuf()
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1.0e6) & ~3) + bytes(buf))
        if self.signing_key is None and len(buf) > 2 and buf[0] == 0xFD and buf[2] & 0x01:
            self.counters.signed_unchecked += 1  # MAVLink 2 incompat flag: signed
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            hb = heartbeat_info(msg, rx)
            if not is_autopilot_heartbeat(hb):
                return
            if self.target_system == 0:
                self.target_system, self.target_component = hb.sysid, hb.compid
            if hb.sysid == self.target_system and hb.compid == self.target_component:
                self.vehicle = hb
            for f in self.listeners:
                f(msg, rx)
            return
        if self.target_system and src != self.target_system:
            return  # another system on the link (a GCS, a second vehicle)
        if kind == "COMMAND_ACK":
            self._on_ack(msg, rx)
        elif kind == "PARAM_VALUE":
            self._on_param(msg)
        else:
            self.telemetry.handle(msg, rx)
        for f in self.listeners:
            f(msg, rx)

    def signing_hint(self) -> str:
        """Why commands may go unanswered: the vehicle signs and we do not."""
        if self.signing_key is None and self.counters.signed_unchecked:
            return " (the vehicle signs its messages and refuses unsigned ones: give --signing-key)"
        return ""

    # -- heartbeat ----------------------------------------------------------------------------
    def heartbeat_age_s(self, now_s: float | None = None) -> float:
        if self.vehicle is None:
            return math.inf
        return (self.clock() if now_s is None else now_s) - self.vehicle.rx_s

    def wait_for(
        self,
        predicate: Callable[[], bool],
        timeout_s: float,
        tick: Callable[[], None] | None = None,
        step_s: float = 0.02,
    ) -> bool:
        """Poll until predicate() holds or timeout_s passes; `tick` runs every iteration."""
        deadline = self.clock() + timeout_s
        while True:
            if predicate():
                return True
            now = self.clock()
            if now >= deadline:
                return False
            self.poll(min(step_s, deadline - now))
            if tick is not None:
                tick()

    def wait_heartbeat(self, timeout_s: float) -> HeartbeatInfo | None:
        self.send_heartbeat_if_due()
        self.wait_for(lambda: self.vehicle is not None, timeout_s)
        return self.vehicle

    # -- commands -----------------------------------------------------------------------------
    def command(
        self,
        command: int,
        params=(),
        name: str | None = None,
        retry_s: float = 0.5,
        max_attempts: int = 3,
        supersede: bool = True,
    ) -> Command:
        """Send a COMMAND_LONG now; the poll loop resends it (confirmation + 1) every retry_s until
        a COMMAND_ACK arrives or max_attempts are used. ACKs carry only the command id, so they
        answer pending commands of that id in the order sent. With `supersede`, older pending
        commands of the same id are dropped (a new mode request replaces an old one)."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(tuple(params)))
        cmd = Command(command, p, name or MAV_CMD_NAMES.get(command, str(command)), retry_s, max_attempts)
        if supersede:
            for old in self._pending:
                if old.command == command and not old.done:
                    old.timed_out = True
                    old.superseded = True
            self._pending = [c for c in self._pending if not c.done]
        self.commands[command] = cmd
        self._pending.append(cmd)
        self._send_command(cmd, self.clock())
        return cmd

    def _send_command(self, cmd: Command, now: float) -> None:
        if cmd.attempts == 0:
            cmd.first_sent_s = now
        self.send(
            self.mav.command_long_encode(
                self.target_system, self.target_component, cmd.command, min(cmd.attempts, 255), *cmd.params
            )
        )
        cmd.attempts += 1
        cmd.last_sent_s = now

    def _on_ack(self, msg, rx: float) -> None:
        cmd = next((c for c in self._pending if c.command == msg.command and not c.done), None)
        if cmd is None:
            return
        tgt = getattr(msg, "target_system", 0)
        if tgt not in (0, self.source_system):
            return  # an ACK for someone else's command
        if msg.result == MAV_RESULT_IN_PROGRESS:
            cmd.in_progress = True
            cmd.last_sent_s = rx  # keep waiting, do not resend
            return
        cmd.result = msg.result
        cmd.result_param2 = getattr(msg, "result_param2", 0)
        cmd.ack_s = rx
        self._pending = [c for c in self._pending if not c.done]

    def command_blocking(self, command: int, params=(), name=None, timeout_s: float = 3.0, **kw) -> Command:
        cmd = self.command(command, params, name, **kw)
        self.wait_for(lambda: cmd.done, timeout_s)
        if not cmd.done:
            cmd.timed_out = True
        return cmd

    def set_message_interval(self, msg_id: int, rate_hz: float) -> Command:
        interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        return self.command(
            MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us), f"SET_MESSAGE_INTERVAL({msg_id})", supersede=False
        )

    def request_message(self, msg_id: int) -> Command:
        return self.command(MAV_CMD_REQUEST_MESSAGE, (msg_id,), f"REQUEST_MESSAGE({msg_id})", supersede=False)

    def arm(self, arm: bool = True, force: bool = False) -> Command:
        return self.command(
            MAV_CMD_COMPONENT_ARM_DISARM,
            (1.0 if arm else 0.0, ARM_FORCE_MAGIC if force else 0.0),
            "ARM" if arm else "DISARM",
        )

    def set_mode(self, custom_mode: int) -> Command:
        ap = self.autopilot
        assert ap is not None, "set_mode needs the autopilot identified"
        return self.command(
            MAV_CMD_DO_SET_MODE, ap.set_mode_params(custom_mode), f"SET_MODE {ap.mode_name(custom_mode)}"
        )

    # -- parameters ---------------------------------------------------------------------------
    def param_read(self, name: str) -> ParamRequest:
        req = ParamRequest(name)
        self.params[name] = req
        self._send_param(req, self.clock())
        return req

    def param_set(self, name: str, value: float, param_type: int) -> ParamRequest:
        req = ParamRequest(name, want=float(value), param_type=param_type)
        self.params[name] = req
        self._send_param(req, self.clock())
        return req

    def _send_param(self, req: ParamRequest, now: float) -> None:
        pid = req.name.encode("ascii")
        if req.want is None:
            self.send(self.mav.param_request_read_encode(self.target_system, self.target_component, pid, -1))
        else:
            ap = self.autopilot
            wire = ap.encode_param(req.want, req.param_type) if ap is not None else req.want
            self.send(self.mav.param_set_encode(self.target_system, self.target_component, pid, wire, req.param_type))
        req.attempts += 1
        req.last_sent_s = now

    def _on_param(self, msg) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode("ascii", "replace")
        name = name.rstrip("\x00")
        ap = self.autopilot
        value = ap.decode_param(msg.param_value, msg.param_type) if ap is not None else float(msg.param_value)
        self.param_cache[name] = (value, msg.param_type)
        req = self.params.get(name)
        if req is None or req.done:
            return
        req.value, req.value_type = value, msg.param_type
        if req.want is not None:
            req.mismatch = not math.isclose(value, req.want, rel_tol=1e-6, abs_tol=1e-6)

    def param_blocking(
        self, name: str, value: float | None = None, param_type: int = 9, timeout_s: float = 3.0
    ) -> ParamRequest:
        req = self.param_read(name) if value is None else self.param_set(name, value, param_type)
        self.wait_for(lambda: req.done, timeout_s)
        if not req.done:
            req.timed_out = True
        return req

    def _tick_requests(self, now: float) -> None:
        for cmd in self._pending:
            if cmd.done or now - cmd.last_sent_s < cmd.retry_s:
                continue
            if cmd.in_progress:
                if now - cmd.last_sent_s > 5.0 * cmd.retry_s:
                    cmd.timed_out = True
                continue
            if cmd.attempts >= cmd.max_attempts:
                cmd.timed_out = True
            else:
                self._send_command(cmd, now)
        if any(c.done for c in self._pending):
            self._pending = [c for c in self._pending if not c.done]
        for req in self.params.values():
            if req.done or now - req.last_sent_s < req.retry_s:
                continue
            if req.attempts >= req.max_attempts:
                req.timed_out = True
            else:
                self._send_param(req, now)


def _reason(exc: Exception) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror.lower()
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


__all__ = ["Link", "LinkError", "Command", "ParamRequest", "MSG_ID_HEARTBEAT"]
