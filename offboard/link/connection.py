"""The transport: one pymavlink connection to one vehicle, and everything about the bytes on it.

It opens the port (TCP: connecting with retries), signs what it sends when given a key, writes both
directions to the .tlog, sends our own HEARTBEAT once a second, counts what it sees, and tracks the
vehicle's heartbeat (the first autopilot heartbeat fixes the target system; messages from other
systems are dropped). Every other message is handed to the subscribers of its type: the command
client, the parameter client and the telemetry (see `offboard.link.link`).

Nothing here blocks for longer than it is asked to: `receive(timeout_s)` waits on the socket with
select and then drains every message that has arrived.
"""

from __future__ import annotations

import errno
import math
import select
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.autopilot import HeartbeatInfo, heartbeat_info, is_autopilot_heartbeat
from offboard.link.endpoint import Endpoint, Transport
from offboard.link.mav import mavutil

# our identity on the link: an onboard controller (MAVSDK-like ids; not 255, which GCSs use)
SOURCE_SYSTEM = 245
SOURCE_COMPONENT = mav.MAV_COMP_ID_ONBOARD_COMPUTER
HEARTBEAT_PERIOD_S = 1.0
MAX_MESSAGES_PER_RECEIVE = 10000  # a flood cannot keep receive() from returning
TLOG_FLUSH_S = 1.0  # a crash of our process loses at most this much of the tlog
RETRYABLE_CONNECT_ERRNOS = (errno.ECONNREFUSED, errno.ECONNRESET, errno.ETIMEDOUT, errno.EHOSTUNREACH, None)

Handler = Callable[[Any, float], object]  # f(msg, rx_s); what it returns is ignored


class LinkError(Exception):
    """The connection cannot be opened or has failed; the message is one line for the user."""


@dataclass(frozen=True)
class LogFailure:
    """The tlog could not be written (a full disk): logging stopped there, the link goes on."""

    t_mono_s: float
    reason: str


@dataclass
class LinkCounters:
    received: int = 0
    sent: int = 0
    bad_data: int = 0
    unsigned_rejected: int = 0
    signed_unchecked: int = 0  # signed messages received while we have no key
    setpoints_sent: int = 0


def _quiet_tcp(conn) -> None:
    """Mark a pymavlink TCP port dead on EOF instead of printing and spinning."""

    def dead(*_a, **_k):
        conn.portdead = True

    conn.handle_eof = dead
    conn.handle_disconnect = dead


class Connection:
    """The MAVLink 2 transport to one vehicle (MAVSDK's connection plus SystemImpl's heartbeats)."""

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        signing_key: bytes | None = None,
        tlog_path: Path | str | None = None,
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
        self.conn: Any = None  # the pymavlink connection
        self.mav: Any = None  # its MAVLink encoder (sequence numbers, signing)
        self._tlog: Any = None
        self.tlog_failure: LogFailure | None = None
        self._tlog_flushed_s = -math.inf
        self.vehicle: HeartbeatInfo | None = None  # newest heartbeat of the vehicle
        self.target_system = 0
        self.target_component = 0
        self.counters = LinkCounters()
        self._handlers: dict[str, list[Handler]] = {}
        self._any_handlers: list[Handler] = []
        self._last_heartbeat_sent = -math.inf
        self._t0 = clock()

    # -- open / close -------------------------------------------------------------------------
    def open(self, timeout_s: float = 10.0) -> None:
        """Open the port (TCP: connect, retrying until timeout_s). Raises LinkError."""
        ep = self.endpoint
        deadline = self.clock() + timeout_s
        while self.conn is None:
            try:
                self.conn = self._connect()
            except OSError as exc:
                errno_ = getattr(exc, "errno", None)
                retryable = ep.transport is Transport.TCP_OUT and errno_ in RETRYABLE_CONNECT_ERRNOS
                if not retryable or self.clock() >= deadline:
                    hint = ""
                    if errno_ == errno.ECONNREFUSED:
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
            _quiet_tcp(self.conn)
        self.mav = self.conn.mav
        if self.signing_key is not None:
            self.conn.setup_signing(self.signing_key, sign_outgoing=True, allow_unsigned_callback=self._unsigned)
        if self.tlog_path is not None:
            # written here for both directions (pymavlink's own logfile misses UDP input); open
            # for the connection's lifetime, closed by close()
            try:
                self._tlog = self._open_tlog()
            except OSError as exc:
                self.tlog_failure = LogFailure(self.clock(), _reason(exc))

    def _open_tlog(self) -> Any:
        """The tlog's file (a test replaces this with a size-limited one)."""
        return open(self.tlog_path, "wb")  # type: ignore[arg-type]

    def _connect(self) -> Any:
        """A pymavlink connection to the endpoint (its type is pymavlink's, untyped)."""
        ep = self.endpoint
        kwargs: dict[str, Any] = dict(
            source_system=self.source_system, source_component=self.source_component, autoreconnect=False
        )
        if ep.transport is Transport.SERIAL:
            kwargs["baud"] = ep.baud
        elif ep.transport is Transport.TCP_OUT:
            kwargs["retries"] = 0
        return mavutil().mavlink_connection(ep.device, **kwargs)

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

    @property
    def is_open(self) -> bool:
        return self.conn is not None

    @property
    def dead(self) -> bool:
        """The port is open but gone (a TCP peer closed it)."""
        return bool(self.conn is not None and getattr(self.conn, "portdead", False))

    # -- sending ------------------------------------------------------------------------------
    def send(self, msg) -> None:
        self.write(self.pack(msg))

    def pack(self, msg) -> bytes:
        """The wire bytes of msg (sequence number, CRC, signature), as pymavlink's send does."""
        m = self.mav
        buf = msg.pack(m)
        m.seq = (m.seq + 1) % 256
        m.total_packets_sent += 1
        m.total_bytes_sent += len(buf)
        return buf

    def write(self, buf: bytes) -> None:
        """Put packed bytes on the wire and in the tlog."""
        self.conn.write(buf)
        self.counters.sent += 1
        self._log(buf)

    def _log(self, buf: bytes) -> None:
        if self._tlog is not None:
            try:
                self._tlog.write(struct.pack(">Q", int(time.time() * 1.0e6) & ~3) + buf)
                if self.clock() - self._tlog_flushed_s >= TLOG_FLUSH_S:
                    self.flush_tlog()
            except Exception as exc:  # the tlog never takes the link down with it
                self._tlog_failed(exc)

    def flush_tlog(self) -> None:
        """Hand what the tlog has buffered to the OS (a crash of our process then loses none of it)."""
        if self._tlog is not None:
            try:
                self._tlog.flush()
            except Exception as exc:
                self._tlog_failed(exc)
            self._tlog_flushed_s = self.clock()

    def _tlog_failed(self, exc: Exception) -> None:
        """A failed tlog write (ENOSPC, EFBIG, EIO, or a bug) stops the tlog, never the link."""
        tlog, self._tlog = self._tlog, None
        reason = _reason(exc) if isinstance(exc, OSError) else f"{type(exc).__name__}: {_reason(exc)}"
        self.tlog_failure = LogFailure(self.clock(), reason)
        try:
            tlog.close()
        except Exception:
            pass

    def time_boot_ms(self) -> int:
        return int((self.clock() - self._t0) * 1000.0)

    def send_heartbeat_if_due(self, now_s: float | None = None) -> None:
        now_s = self.clock() if now_s is None else now_s
        if now_s - self._last_heartbeat_sent >= HEARTBEAT_PERIOD_S:
            self._last_heartbeat_sent = now_s
            self.send(
                self.mav.heartbeat_encode(
                    mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE
                )
            )

    # -- receiving ----------------------------------------------------------------------------
    def subscribe(self, handler: Handler, *message_types: str) -> None:
        """Call handler(msg, rx_s) for every vehicle message of these types (all types if none):
        autopilot heartbeats of any system, everything else from the target system only."""
        if not message_types:
            self._any_handlers.append(handler)
        for kind in message_types:
            self._handlers.setdefault(kind, []).append(handler)

    def receive(self, timeout_s: float = 0.0) -> int:
        """Wait up to timeout_s for data, then hand everything that has arrived to the subscribers.
        Returns the number of messages handled."""
        if self.conn is None:
            raise LinkError("link is closed")
        if timeout_s > 0:
            self._wait_readable(timeout_s)
        n = 0
        while n < MAX_MESSAGES_PER_RECEIVE:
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
        return n

    def _wait_readable(self, timeout_s: float) -> None:
        fd = getattr(self.conn, "fd", None)
        if fd is None:
            time.sleep(timeout_s)
            return
        try:
            select.select([fd], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(timeout_s)

    def _dispatch(self, msg) -> None:
        rx = self.clock()
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters.bad_data += 1
            return
        self.counters.received += 1
        buf = bytes(msg.get_msgbuf())
        self._log(buf)
        if self.signing_key is None and len(buf) > 2 and buf[0] == 0xFD and buf[2] & mav.MAVLINK_IFLAG_SIGNED:
            self.counters.signed_unchecked += 1
        if kind == "HEARTBEAT":
            if not self._on_heartbeat(msg, rx):
                return
        elif self.target_system and msg.get_srcSystem() != self.target_system:
            return  # another system on the link (a GCS, a second vehicle)
        for handler in self._handlers.get(kind, ()):
            handler(msg, rx)
        for handler in self._any_handlers:
            handler(msg, rx)

    def _on_heartbeat(self, msg, rx: float) -> bool:
        """Track the vehicle's heartbeat; False for a heartbeat that is not an autopilot's."""
        hb = heartbeat_info(msg, rx)
        if not is_autopilot_heartbeat(hb):
            return False
        if self.target_system == 0:
            self.target_system, self.target_component = hb.sysid, hb.compid
        if hb.sysid == self.target_system and hb.compid == self.target_component:
            self.vehicle = hb
        return True

    # -- liveness -----------------------------------------------------------------------------
    def heartbeat_age_s(self, now_s: float | None = None) -> float:
        if self.vehicle is None:
            return math.inf
        return (self.clock() if now_s is None else now_s) - self.vehicle.rx_s

    def signing_hint(self) -> str:
        """Why commands may go unanswered: the vehicle signs and we do not."""
        if self.signing_key is None and self.counters.signed_unchecked:
            return " (the vehicle signs its messages and refuses unsigned ones: give --signing-key)"
        return ""


def _reason(exc: Exception) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror.lower()
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]
