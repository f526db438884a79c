"""The vehicle's server socket: one transport (UDP like PX4 SITL's offboard link, or a TCP
server with one client at a time like ArduPilot SITL's SERIAL0) and one MAVLink 2 codec.

Receiving never raises: every frame that does not decode (bad prefix, bad CRC, unknown message id,
wrong length, truncated at the end of a datagram, a missing / wrong / replayed signature) is
counted in `counters` by reason and dropped. With a signing key, outgoing frames are signed and
incoming frames must carry a valid signature with a timestamp newer than the last one seen on
their (link, system, component) stream, as pymavlink's signing code checks, the signature checked
first: a frame with a wrong one never moves its stream's timestamp (offboard.link.signing; in
pymavlink's order one forged frame stamped near 2^48 made every genuine one a replay). Only
RADIO_STATUS may arrive unsigned (the same exception PX4 and ArduPilot make for radios). A stream
seen for the first time must not be older than the vehicle's own timestamp at start (the wall
clock, or the timestamp kept in the signing state file across restarts, whichever is later:
`sim.signing_state`), so that signed frames captured before a restart are refused: pymavlink alone
accepts a new stream up to a minute old.
"""

from __future__ import annotations

import errno
import socket
from collections import Counter
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link import wire
from offboard.link.endpoint import parse_host_port
from offboard.link.signing import frame_timestamp, verify_signature_first
from sim import signing_state

_MAX_DATAGRAM = 65535
MAX_BATCH_BYTES = 1400  # below a typical MTU
MAX_TCP_BACKLOG = 1 << 20  # bytes queued for a slow TCP client before frames are dropped


def parse_hostport(text: str, destination: bool = False) -> tuple[str, int]:
    """HOST:PORT as offboard.link.endpoint.parse_host_port parses it (the one parser of ports):
    port 0 (a free one) only where a socket is bound, not where it is a destination; ValueError."""
    return parse_host_port(text, destination)


class Transport(str, Enum):
    UDP = "udp"  # bind (host, port), send to the target and to whoever last sent to us
    TCP = "tcp"  # listen on (host, port), one client at a time


@dataclass(frozen=True)
class SocketSpec:
    """Transport.UDP: bind (host, port) and default target (host, port); Transport.TCP: listen
    on bind (host, port)."""

    kind: Transport
    bind: tuple[str, int]
    target: tuple[str, int] | None = None

    def describe(self, bound: tuple[str, int] | None = None) -> str:
        b = bound or self.bind
        if self.kind == Transport.UDP:
            t = self.target
            return f"udp {b[0]}:{b[1]} -> {t[0]}:{t[1]}" if t else f"udp {b[0]}:{b[1]}"
        return f"tcp {b[0]}:{b[1]}"


class _Writer:
    """pymavlink's MAVLink.send writes here; bytes go to the transport."""

    def __init__(self, server_socket: ServerSocket):
        self._socket = server_socket

    def write(self, data: bytes) -> None:
        self._socket._send_bytes(data)


class ServerSocket:
    """Socket + codec. `start()` opens the socket; `receive()` returns decoded messages; `send(msg)`
    encodes (and signs) one message to the current peer."""

    def __init__(
        self,
        spec: SocketSpec,
        sysid: int,
        compid: int,
        signing_key: bytes | None = None,
        signing_state_path: Path | None = None,
    ):
        self.spec = spec
        self.sysid = sysid
        self.compid = compid
        self.signing_key = signing_key
        self.counters: Counter[str] = Counter()
        self.codec = mav.MAVLink(_Writer(self), sysid, compid)
        self.codec.robust_parsing = True
        self._sock: socket.socket | None = None
        self._listen: socket.socket | None = None
        self._peer: tuple[str, int] | None = spec.target  # UDP: the last valid sender; TCP: the client
        self._target: tuple[str, int] | None = spec.target  # resolved by start(), to compare with senders
        self._batch: list[bytes] | None = None
        self._out = bytearray()  # TCP: whole frames not yet taken by the socket
        self.bound: tuple[str, int] | None = None
        self._signing_file = signing_state.SigningStateFile(signing_state_path)
        self._signing_floor = 0  # a new signed stream older than this is refused
        if signing_key is not None:
            self._setup_signing(signing_key)

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        if self.spec.kind == Transport.UDP:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.bind(self.spec.bind)
            s.setblocking(False)
            self._sock = s
            self.bound = s.getsockname()[:2]
            if self.spec.target is not None:
                self._target = (socket.gethostbyname(self.spec.target[0]), self.spec.target[1])
                self._peer = self._target
        elif self.spec.kind == Transport.TCP:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(self.spec.bind)
            s.listen(1)
            s.setblocking(False)
            self._listen = s
            self.bound = s.getsockname()[:2]
        else:
            raise ValueError(f"unknown endpoint kind {self.spec.kind!r}")

    def close(self) -> None:
        self.save_signing_state()
        for s in (self._sock, self._listen):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._sock = self._listen = None

    def describe(self) -> str:
        return self.spec.describe(self.bound)

    @property
    def connected(self) -> bool:
        """UDP: someone to send to; TCP: a client is connected."""
        return self._peer is not None if self.spec.kind == Transport.UDP else self._sock is not None

    def fileno_list(self) -> list[socket.socket]:
        out = []
        if self._sock is not None:
            out.append(self._sock)
        if self._listen is not None and self._sock is None:
            out.append(self._listen)  # one client at a time: accept only when free
        return out

    # -- signing --------------------------------------------------------------------------------
    def _setup_signing(self, key: bytes) -> None:
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
        sg = self.codec.signing
        sg.secret_key = key
        sg.sign_outgoing = True
        sg.link_id = 0
        sg.timestamp = self._signing_floor = self._signing_file.start_timestamp()
        sg.allow_unsigned_callback = self._allow_unsigned
        check = self.codec.check_signature

        def counted_check(msgbuf, src_system, src_component, _check=check):
            # reached with a valid signature only (verify_signature_first, below): a forged frame
            # cannot move its stream's timestamp; what is refused here is refused for its timestamp
            # (not newer than its stream's last, or a new stream older than the vehicle's start)
            link_id = msgbuf[-13]
            ts = frame_timestamp(msgbuf)
            last = sg.stream_timestamps.get((link_id, src_system, src_component))
            if last is None and ts < self._signing_floor:
                self.counters["rejected_replayed"] += 1  # signed before this vehicle started
                return False
            ok = _check(msgbuf, src_system, src_component)
            if not ok:
                self.counters["rejected_replayed"] += 1
            return ok

        self.codec.check_signature = counted_check
        verify_signature_first(self.codec, self._forged)

    def _forged(self, _frame) -> None:
        self.counters["rejected_bad_signature"] += 1

    def save_signing_state(self, force: bool = True) -> None:
        """Keep the signing timestamp (with a state file): at close, and at most SAVE_PERIOD_S
        apart while frames arrive (`receive`)."""
        if self.signing_key is not None and not self._signing_file.save(self.codec.signing.timestamp, force):
            self.counters["signing_state_save_error"] += 1

    def _allow_unsigned(self, codec, msg_id: int) -> bool:
        if msg_id == mav.MAVLINK_MSG_ID_RADIO_STATUS:
            return True
        self.counters["rejected_unsigned"] += 1
        return False

    # -- receiving ------------------------------------------------------------------------------
    def receive(self) -> list:
        """Every decoded message waiting now (non-blocking)."""
        out: list = []
        if self._listen is not None and self._sock is None:
            self._accept()
        if self._sock is None:
            return out
        if self.spec.kind == Transport.UDP:
            for _ in range(256):
                try:
                    data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as exc:  # ICMP port unreachable from a previous send, etc.
                    if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                        continue
                    break
                n_before = len(out)
                self._decode(data, out)
                self._reset_partial()
                if len(out) > n_before:
                    # also answer whoever last sent a valid (and, with a key, signed) frame;
                    # garbage or rejected frames cannot redirect the telemetry, and no sender can
                    # take it from the configured target (`_udp_destinations`)
                    self._peer = addr[:2]
        else:
            for _ in range(64):
                try:
                    data = self._sock.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    data = b""
                if not data:
                    self._drop_client()
                    break
                self._decode(data, out)
        if out:
            self.save_signing_state(force=False)
        return out

    def _decode(self, data: bytes, out: list) -> None:
        try:
            msgs = wire.parse_datagram(self.codec, data)  # codec.parse_buffer's messages, faster
        except Exception as exc:  # robust_parsing should prevent this; count and go on
            self.counters["decode_exception"] += 1
            self.counters[f"decode_exception:{type(exc).__name__}"] += 1
            self._reset_partial(force=True)
            return
        for m in msgs or ():
            kind = m.get_type()
            if kind.startswith("UNKNOWN"):
                self.counters["unknown_id"] += 1
            elif kind == "BAD_DATA":
                self.counters["bad_data"] += 1
                self.counters[f"bad_data:{_reason_key(getattr(m, 'reason', ''))}"] += 1
            else:
                self.counters["received"] += 1
                out.append(m)

    def _reset_partial(self, force: bool = False) -> None:
        """A datagram carries whole frames: bytes left over are a truncated frame, dropped so
        they cannot swallow the next datagram."""
        c = self.codec
        if force or c.buf_len() > 0:
            if not force:
                self.counters["bad_data"] += 1
                self.counters["bad_data:truncated"] += 1
            c.buf = bytearray()
            c.buf_index = 0
            c.expected_length = mav.HEADER_LEN_V1 + 2

    def _accept(self) -> None:
        if self._listen is None:
            return
        try:
            conn, addr = self._listen.accept()
        except (BlockingIOError, InterruptedError, OSError):
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = conn
        self._peer = addr[:2]
        self.counters["tcp_clients"] += 1
        self._reset_partial(force=True)

    def _drop_client(self) -> None:
        try:
            if self._sock is not None:
                self._sock.close()
        except OSError:
            pass
        self._sock = None
        self._peer = None
        self._out = bytearray()
        self._reset_partial(force=True)

    # -- sending --------------------------------------------------------------------------------
    def send(self, msg) -> None:
        """A message, or (its class, its constructor's arguments): sent without making it."""
        if self.connected:  # codec.send(msg) through offboard.link.wire: the same bytes, faster
            wire.send_args(self.codec, *msg) if isinstance(msg, tuple) else wire.send(self.codec, msg)

    def begin_batch(self) -> None:
        """Collect frames until flush(): the telemetry of one step goes out in as few datagrams as
        fit in MAX_BATCH_BYTES (several MAVLink frames per UDP datagram, as PX4 packs its UDP
        sends; every MAVLink parser reads them as a byte stream)."""
        self._batch = []

    def flush(self) -> None:
        batch, self._batch = self._batch, None
        if not batch:
            return
        chunk: list[bytes] = []
        size = 0
        for frame in batch:
            if size + len(frame) > MAX_BATCH_BYTES and chunk:
                self._send_bytes(b"".join(chunk))
                chunk, size = [], 0
            chunk.append(frame)
            size += len(frame)
        if chunk:
            self._send_bytes(b"".join(chunk))

    def _send_bytes(self, data: bytes) -> None:
        if self._batch is not None:
            self._batch.append(bytes(data))
            return
        if self._sock is None:
            return
        if self.spec.kind == Transport.TCP:
            # a TCP stream must never carry half a frame: whole frames queue here and go out as the
            # client reads; a client too slow for MAX_TCP_BACKLOG loses whole frames, counted
            if len(self._out) + len(data) > MAX_TCP_BACKLOG:
                self.counters["send_dropped"] += 1
                return
            self._out += data
            self.counters["sent"] += 1
            self.pump()
            return
        for dest in udp_destinations(self._target, self._peer):
            try:
                self._sock.sendto(data, dest)
                self.counters["sent"] += 1
            except (BlockingIOError, InterruptedError):
                self.counters["send_dropped"] += 1
            except OSError:
                self.counters["send_error"] += 1

    def pump(self) -> None:
        """Write as much of the TCP backlog as the socket takes now."""
        if self._sock is None or not self._out:
            return
        try:
            n = self._sock.send(self._out)
            del self._out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self.counters["send_error"] += 1
            self._drop_client()

    def set_send_buffer_bytes(self, n_bytes: int) -> None:
        """The kernel send buffer of the current client's socket (a test makes it small to see the
        TCP backlog at work)."""
        if self._sock is not None:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, n_bytes)

    @property
    def backlog_bytes(self) -> int:
        return len(self._out)


def udp_destinations(target: tuple[str, int] | None, peer: tuple[str, int] | None) -> tuple[tuple[str, int], ...]:
    """Where UDP frames go: the configured target always (PX4 SITL's remote port: the runner
    listens there), and the last valid sender when it is another address (a GCS or a script
    talking to us). A local client streaming frames at the vehicle so cannot starve the target."""
    if target is None:
        return () if peer is None else (peer,)
    if peer is None or peer == target:
        return (target,)
    return (target, peer)


def vehicle_socket(options) -> ServerSocket:
    """The server socket of a vehicle's options (sim.vehicle.VehicleOptions)."""
    o = options
    return ServerSocket(o.server_socket, o.sysid, o.compid, o.signing_key, o.signing_state)


def _reason_key(reason: str) -> str:
    r = reason.lower()
    if "signature" in r:
        return "signature"
    if "crc" in r:
        return "crc"
    if "prefix" in r:
        return "prefix"
    if "unknown mavlink message id" in r or "unknown message" in r:
        return "unknown_id"
    if "length" in r or "needs" in r or "unpack" in r:
        return "length"
    return "other"
