"""The transport: one pymavlink connection to one vehicle, and everything about the bytes on it.

It opens the port (TCP: connecting with retries), signs what it sends when given a key (and checks
a frame's signature before its timestamp may move its stream's replay state: offboard.link.signing),
writes both directions to the .tlog, sends our own HEARTBEAT once a second, counts what it sees,
and tracks the vehicle's heartbeat. The first autopilot heartbeat (not a GCS's, a companion
computer's, a camera's: `is_autopilot_heartbeat`) fixes the target system and component: from then
on only that component speaks for the vehicle. Messages from other systems are dropped, and so are
those from other components of the vehicle's system, counted (`foreign_component_dropped`) and said
once through `on_note`: a companion's visual odometry behind the same router must not fly us as
the autopilot's estimate. Over UDP it also pins the vehicle's address: once that heartbeat has
come from one source address, datagrams from any other address are dropped unread and counted
(said once), so a local sender cannot pose as the vehicle with its system id nor redirect our
setpoints. Every other message is handed to the subscribers of its type: the command client, the
parameter client and the telemetry (see `offboard.link.link`).

Nothing here blocks for longer than it is asked to: `receive(timeout_s)` waits on the socket with
select and then drains every message that has arrived.
"""

from __future__ import annotations

import errno
import math
import select
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link import wire
from offboard.link.autopilot import HeartbeatInfo, heartbeat_info, is_autopilot_heartbeat
from offboard.link.endpoint import Endpoint, Transport
from offboard.link.mav import mavutil
from offboard.link.signing import verify_signature_first
from offboard.link.tlog import LogFailure, TlogFile, reason_of

# our identity on the link: an onboard controller (MAVSDK-like ids; not 255, which GCSs use)
SOURCE_SYSTEM = 245
SOURCE_COMPONENT = mav.MAV_COMP_ID_ONBOARD_COMPUTER
HEARTBEAT_PERIOD_S = 1.0
MAX_MESSAGES_PER_RECEIVE = 10000  # a flood cannot keep receive() from returning
MAX_FOREIGN_DATAGRAMS_PER_READ = 1000  # nor can a flood from another address
UDP_MAX_DATAGRAM = 65535
RETRYABLE_CONNECT_ERRNOS = (errno.ECONNREFUSED, errno.ECONNRESET, errno.ETIMEDOUT, errno.EHOSTUNREACH, None)

Handler = Callable[[Any, float], object]  # f(msg, rx_s); what it returns is ignored


class LinkError(Exception):
    """The connection cannot be opened or has failed; the message is one line for the user."""


@dataclass
class LinkCounters:
    received: int = 0
    sent: int = 0
    bad_data: int = 0
    unsigned_rejected: int = 0  # refused with a key: unsigned, or signed but not with our key
    bad_signature_dropped: int = 0  # of those, signed frames whose signature is not our key's
    replayed_dropped: int = 0  # and those with our key's signature but an old timestamp (a replay)
    signed_unchecked: int = 0  # signed messages received while we have no key
    setpoints_sent: int = 0
    foreign_source_dropped: int = 0  # UDP datagrams from an address other than the pinned vehicle's
    foreign_component_dropped: int = 0  # messages from another component of the vehicle's system


def _setup_signing(conn, key: bytes, counters: LinkCounters) -> None:
    """Sign what we send; refuse (and count) what is unsigned, forged or replayed. The signature is
    checked before a frame's timestamp may move its stream's replay state (offboard.link.signing)."""

    def unsigned(_mav, _msg_id) -> bool:  # also called for a frame whose signature failed
        counters.unsigned_rejected += 1
        return False

    def forged(_frame) -> None:
        counters.bad_signature_dropped += 1

    def replayed(_frame) -> None:
        counters.replayed_dropped += 1

    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=unsigned)
    verify_signature_first(conn.mav, forged, replayed)


def _wait_readable(conn, timeout_s: float) -> None:
    fd = getattr(conn, "fd", None)
    if fd is None:
        time.sleep(timeout_s)
        return
    try:
        select.select([fd], [], [], timeout_s)
    except (OSError, ValueError):
        time.sleep(timeout_s)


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
        self.tlog = TlogFile(clock)
        self.vehicle: HeartbeatInfo | None = None  # newest heartbeat of the vehicle
        self.target_system = 0
        self.target_component = 0
        self.counters = LinkCounters()
        self._handlers: dict[str, list[Handler]] = {}
        self._any_handlers: list[Handler] = []
        self._last_heartbeat_sent = -math.inf
        self._t0 = clock()
        self.vehicle_address: tuple[str, int] | None = None  # UDP: pinned by the vehicle's first heartbeat
        self.on_note: Callable[[str], None] | None = None  # one-line notes for the caller's log
        # every valid message from the vehicle's address, as bytes (a GCS forward: link.gcs_forward)
        self.on_received: Callable[[bytes], None] | None = None
        self._udp_queue: deque = deque()  # (message, source address) parsed from one datagram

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
            _setup_signing(self.conn, self.signing_key, self.counters)
        if self.tlog_path is not None:
            # written here for both directions (pymavlink's own logfile misses UDP input); open
            # for the connection's lifetime, closed by close()
            self.tlog.open(self._open_tlog)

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

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
            self.conn = None
        self.tlog.close()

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
        buf = wire.pack(msg, m)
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
        self.tlog.write(buf)

    def flush_tlog(self) -> None:
        """Hand what the tlog has buffered to the OS (offboard.link.tlog)."""
        self.tlog.flush()

    @property
    def tlog_failure(self) -> LogFailure | None:
        """Why the tlog stopped (a full disk), or None."""
        return self.tlog.failure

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
        """Call handler(msg, rx_s) for every message of these types (all types if none) from the
        vehicle's autopilot: the target system's target component (`_from_the_autopilot`)."""
        if not message_types:
            self._any_handlers.append(handler)
        for kind in message_types:
            self._handlers.setdefault(kind, []).append(handler)

    def receive(self, timeout_s: float = 0.0) -> int:
        """Wait up to timeout_s for data, then hand everything that has arrived to the subscribers.
        Returns the number of messages handled."""
        if self.conn is None:
            raise LinkError("link is closed")
        if timeout_s > 0 and not self._udp_queue:
            _wait_readable(self.conn, timeout_s)
        n = 0
        udp = self.endpoint.transport in (Transport.UDP_IN, Transport.UDP_OUT) and hasattr(self.conn, "port")
        while n < MAX_MESSAGES_PER_RECEIVE:
            addr = None
            try:
                if udp:
                    msg, addr = self._next_udp_message()
                else:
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
            self._dispatch(msg, addr)
        return n

    def _next_udp_message(self) -> tuple[Any, tuple[str, int] | None]:
        """(message, source address) of the next message over UDP, (None, None) when none waits.
        A datagram is parsed whole so that each message is known by the address it came from
        (pymavlink's recv_msg reads a datagram per message and loses that)."""
        conn = self.conn
        foreign = 0
        while not self._udp_queue:
            data, addr = conn.port.recvfrom(UDP_MAX_DATAGRAM)
            if not data:
                return None, None
            addr = (addr[0], addr[1])
            if self.vehicle_address is not None and addr != self.vehicle_address:
                self._foreign_datagram(addr)
                foreign += 1
                if foreign >= MAX_FOREIGN_DATAGRAMS_PER_READ:
                    return None, None
                continue
            if getattr(conn, "udp_server", False) and self.vehicle_address is None:
                conn.clients.add(addr)  # as pymavlink's udpin: answer whoever sent
                conn.clients_last_alive[addr] = time.time()
            if conn.first_byte:
                conn.auto_mavlink_version(data)
            for m in wire.parse_datagram(conn.mav, data):  # what parse_char returns, faster
                conn.post_message(m)
                self._udp_queue.append((m, addr))
        return self._udp_queue.popleft()

    def _foreign_datagram(self, addr: tuple[str, int]) -> None:
        self.counters.foreign_source_dropped += 1
        if self.counters.foreign_source_dropped == 1:
            self._note(
                f"ignoring MAVLink from {addr[0]}:{addr[1]}: the vehicle is pinned at "
                f"{self.vehicle_address[0]}:{self.vehicle_address[1]}"  # type: ignore[index]
            )

    def _note(self, text: str) -> None:
        if self.on_note is not None:
            self.on_note(text)

    def _pin(self, addr: tuple[str, int]) -> None:
        """From now on only addr is the vehicle (and, listening, the only address we send to)."""
        self.vehicle_address = addr
        conn = self.conn
        if getattr(conn, "udp_server", False):
            conn.clients = {addr}
            conn.clients_last_alive = {addr: time.time()}
        self._udp_queue = deque(item for item in self._udp_queue if item[1] == addr)

    def _dispatch(self, msg, addr: tuple[str, int] | None = None) -> None:
        rx = self.clock()
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters.bad_data += 1
            return
        self.counters.received += 1
        buf = bytes(msg.get_msgbuf())
        self._log(buf)
        if self.on_received is not None:
            self.on_received(buf)
        if self.signing_key is None and len(buf) > 2 and buf[0] == 0xFD and buf[2] & mav.MAVLINK_IFLAG_SIGNED:
            self.counters.signed_unchecked += 1
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, rx, addr)
        if not self._from_the_autopilot(msg):
            return
        for handler in self._handlers.get(kind, ()):
            handler(msg, rx)
        for handler in self._any_handlers:
            handler(msg, rx)

    def _on_heartbeat(self, msg, rx: float, addr: tuple[str, int] | None = None) -> None:
        """Track the vehicle's heartbeat; the first autopilot heartbeat fixes the target system and
        component (and, over UDP, pins its address)."""
        hb = heartbeat_info(msg, rx)
        if not is_autopilot_heartbeat(hb):
            return
        if self.target_system == 0:
            self.target_system, self.target_component = hb.sysid, hb.compid
            if addr is not None:
                self._pin(addr)
        if hb.sysid == self.target_system and hb.compid == self.target_component:
            self.vehicle = hb

    def _from_the_autopilot(self, msg) -> bool:
        """Only the vehicle's autopilot speaks for it: nothing before its heartbeat; another system
        (a GCS, a second vehicle) is not ours; another component of its system (a companion's visual
        odometry behind a router, a camera, a gimbal) is dropped, counted and said once, so that its
        ODOMETRY, position, attitude, landed state, mode or acknowledgements are never the vehicle's."""
        if not self.target_system or msg.get_srcSystem() != self.target_system:
            return False
        compid = msg.get_srcComponent()
        if compid == self.target_component:
            return True
        self.counters.foreign_component_dropped += 1
        if self.counters.foreign_component_dropped == 1:
            self._note(
                f"ignoring {msg.get_type()} from component {compid} of system {self.target_system}: "
                f"only the autopilot (component {self.target_component}) speaks for the vehicle"
            )
        return False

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


_reason = reason_of
