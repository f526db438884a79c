"""The runner's flight forwarded to a ground station (`--gcs URL`), as MAVProxy's `--out` does.

Every message the runner receives from the vehicle goes to the GCS as the vehicle sent it (its
bytes: sysid, sequence, signature unchanged), so QGroundControl or MAVProxy shows the vehicle while
the runner flies it. The runner's own messages (setpoints, heartbeat) do not go to the GCS: the
vehicle's ATTITUDE_TARGET already shows what it flies.

From the GCS back to the vehicle, the rule is: forward what watches the vehicle or takes it away
from the runner, refuse what would fly it beside the runner (`refusal`). Forwarded: reads
(parameters, REQUEST_MESSAGE, mission download), and the GCS's takeovers: a mode change to any
mode but the runner's own (Hold, Land, RTL, Position...), NAV_LAND, NAV_RETURN_TO_LAUNCH, a
disarm (the vehicle's own rules refuse it in the air unless forced). The runner already treats
"the vehicle left OFFBOARD / GUIDED or disarmed" as a takeover: it stops streaming and commands
nothing (docs/runner.md, Failsafes), so a human at the GCS can always take the vehicle back, which
is what a ground station is for. Refused (dropped, counted by reason, noted once in the flight's
journal):
- the GCS's HEARTBEAT: the vehicle would take the GCS for its ground station, and its GCS-loss
  failsafe (PX4 NAV_DLL_ACT, ArduPilot FS_GCS_ENABLE) would act when the GCS goes away: a GCS
  closing must never end the flight;
- setpoints and sticks (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_*, MANUAL_CONTROL,
  RC_CHANNELS_OVERRIDE): a second controller interleaved with the runner's;
- stream rates (REQUEST_DATA_STREAM, MAV_CMD_SET_MESSAGE_INTERVAL): the vehicle keeps one set of
  rates per link and the GCS shares the runner's, so MAVProxy's 4 Hz request would starve the
  runner's 100 Hz telemetry (its stale-telemetry failsafe);
- PARAM_SET (and MAV_CMD_DO_SET_PARAMETER): the runner checked and set the parameters its
  failsafes rely on before arming and restores them after;
- arming, NAV_TAKEOFF and a mode change into the runner's own mode (PX4 OFFBOARD, ArduPilot GUIDED
  / GUIDED_NOGPS): they would put the vehicle under a controller the runner is not running;
- mission, fence and rally writes (MISSION_COUNT, MISSION_ITEM*, MISSION_CLEAR_ALL, ...): they
  would replace what the runner set up (its fence, when it uploads one);
- everything, when the runner's link is signed: the vehicle accepts only signed frames, and the
  runner signing a local, unauthenticated GCS's frames for it would hand that GCS the key's trust.

A GCS that is unreachable, slow or gone never affects the flight: the GCS's socket is opened,
written and read by a thread of its own; the runner's thread only appends the vehicle's bytes to a
bounded queue (dropped, counted, when the GCS does not keep up) and takes the GCS's parsed
messages from another, without waiting, at most FROM_GCS_PER_POLL per poll (a GCS that floods
cannot take the runner's cycle; what exceeds FROM_GCS_MESSAGES waiting is dropped, counted). A
GCS connection that fails is reopened every `REOPEN_S`; a TCP connect that hangs (an unroutable
address) holds only that thread.
"""

from __future__ import annotations

import errno
import math
import select
import socket
import threading
import time
from collections import Counter, deque
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.endpoint import Endpoint, Transport
from offboard.link.mav import mavutil
from offboard.link.modes import CopterMode, Px4MainMode, px4_split_custom_mode

REOPEN_S = 2.0  # between attempts to open the GCS's connection
QUEUE_MESSAGES = 20000  # vehicle messages waiting for the GCS (~4 s of lockstep telemetry)
FROM_GCS_MESSAGES = 1000  # GCS messages waiting for the runner (more are dropped, counted)
FROM_GCS_PER_POLL = 20  # taken per runner poll: a GCS that floods cannot take the runner's cycle
MAX_DATAGRAM_BYTES = 1400  # frames packed per UDP datagram, as the vehicle packs them
POLL_S = 0.01  # the thread's wait for the GCS socket: the forward's added latency, at most
MAX_TCP_BACKLOG = 1 << 20  # bytes waiting for a slow TCP GCS before whole frames are dropped

_SETPOINTS = frozenset(
    {
        "SET_ATTITUDE_TARGET",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_GLOBAL_INT",
        "MANUAL_CONTROL",
        "RC_CHANNELS_OVERRIDE",
        "SET_ACTUATOR_CONTROL_TARGET",
    }
)
_MISSION_WRITES = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM",
        "MISSION_ITEM_INT",
        "MISSION_CLEAR_ALL",
        "MISSION_WRITE_PARTIAL_LIST",
        "MISSION_SET_CURRENT",
    }
)
_COPTER_RUNNER_MODES = frozenset({int(CopterMode.GUIDED), int(CopterMode.GUIDED_NOGPS)})


def _runner_mode(custom_mode: float, main_mode: float | None, autopilot: int | None) -> bool:
    """Whether a requested mode is one the runner flies in (PX4 OFFBOARD, ArduPilot GUIDED /
    GUIDED_NOGPS). Before the vehicle's heartbeat names its autopilot, either reading counts."""
    if not math.isfinite(custom_mode):
        return False
    px4_main = main_mode if main_mode is not None else px4_split_custom_mode(int(custom_mode))[0]
    px4 = px4_main == Px4MainMode.OFFBOARD
    copter = int(custom_mode) in _COPTER_RUNNER_MODES
    if autopilot == mav.MAV_AUTOPILOT_PX4:
        return px4
    if autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return copter
    return px4 or copter


def _command_refusal(command: int, params: tuple[float, ...], autopilot: int | None) -> str:
    if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
        return "stream rate"
    if command == mav.MAV_CMD_DO_SET_PARAMETER:
        return "parameter set"
    if command == mav.MAV_CMD_COMPONENT_ARM_DISARM and params[0] == 1:
        return "arm"
    if command == mav.MAV_CMD_NAV_TAKEOFF:
        return "take-off"
    if command == mav.MAV_CMD_DO_SET_MODE:
        # PX4: param2 main mode, param3 sub mode; ArduPilot: param2 the mode number
        px4_main = params[1] if autopilot != mav.MAV_AUTOPILOT_ARDUPILOTMEGA else None
        if _runner_mode(params[1], px4_main, autopilot):
            return "mode into the runner's"
    return ""


# refused whatever their content (the reasons are in the module docstring)
_REFUSED_TYPES: dict[str, str] = {
    "HEARTBEAT": "heartbeat",
    "REQUEST_DATA_STREAM": "stream rate",
    "PARAM_SET": "parameter set",
    **{kind: "setpoint" for kind in _SETPOINTS},
    **{kind: "mission write" for kind in _MISSION_WRITES},
}


def refusal(msg: Any, autopilot: int | None = None, signed: bool = False) -> str:
    """Why a GCS message is not forwarded to the vehicle ("" when it is): the rule of the module
    docstring. `autopilot`: the vehicle's MAV_AUTOPILOT (None before its heartbeat); `signed`: the
    runner's link is signed."""
    kind = msg.get_type()
    if signed:
        return "signed link"
    if kind in _REFUSED_TYPES:
        return _REFUSED_TYPES[kind]
    if kind == "SET_MODE":
        return "mode into the runner's" if _runner_mode(msg.custom_mode, None, autopilot) else ""
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        return _command_refusal(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4), autopilot)
    return ""


class GcsForward:
    """The forward to one GCS address (see module docstring). `start()` starts its thread; the
    runner's thread calls `from_vehicle(bytes)` for every message received and `take_from_gcs()`
    for what the GCS sent; `close()` stops the thread."""

    def __init__(self, endpoint: Endpoint, *, queue_messages: int = QUEUE_MESSAGES, reopen_s: float = REOPEN_S):
        self.endpoint = endpoint
        self.reopen_s = reopen_s
        self.counters: Counter[str] = Counter()
        self._to_gcs: deque[bytes] = deque()
        self._queue_messages = queue_messages
        self._from_gcs: deque[Any] = deque()
        self._notes: deque[str] = deque(maxlen=100)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn: Any = None
        self._backlog = bytearray()  # TCP: whole frames the socket has not taken yet

    # -- the runner's side: never waits -------------------------------------------------------------
    def from_vehicle(self, buf: bytes) -> None:
        """One message from the vehicle, for the GCS (dropped, counted, when the queue is full)."""
        if len(self._to_gcs) >= self._queue_messages:
            self.counters["dropped_queue_full"] += 1
            return
        self._to_gcs.append(buf)

    def take_from_gcs(self, limit: int = FROM_GCS_PER_POLL) -> list[Any]:
        """The GCS's oldest messages (parsed), at most `limit`."""
        out: list[Any] = []
        while self._from_gcs and len(out) < limit:
            out.append(self._from_gcs.popleft())
        return out

    def take_notes(self) -> list[str]:
        out = []
        while self._notes:
            out.append(self._notes.popleft())
        return out

    def note_once(self, key: str, text: str) -> None:
        """A one-line note for the flight's journal, the first time `key` happens."""
        self.counters[f"note:{key}"] += 1
        if self.counters[f"note:{key}"] == 1:
            self._notes.append(text)

    # -- lifecycle --------------------------------------------------------------------------------
    def start(self) -> GcsForward:
        self._thread = threading.Thread(target=self._run, name="gcs-forward", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float = 1.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)  # a connect that hangs stays behind, a daemon
        self._close_conn()

    @property
    def connected(self) -> bool:
        return self._conn is not None

    # -- the thread ---------------------------------------------------------------------------------
    def _run(self) -> None:
        next_open = 0.0
        while not self._stop.is_set():
            if self._conn is None:
                now = time.monotonic()
                if now < next_open:
                    self._to_gcs.clear()  # nobody to send to: nothing to keep
                    self._stop.wait(min(0.05, next_open - now))
                    continue
                next_open = now + self.reopen_s
                self._open()
                continue
            try:
                self._send_waiting()
                self._read()
            except Exception as exc:  # a GCS's failure is the GCS's: close, reopen later
                self.counters["gcs_error"] += 1
                self.note_once("gcs_error", f"gcs {self.endpoint.text}: {type(exc).__name__}: {exc}; reopening")
                self._close_conn()

    def _open(self) -> None:
        ep = self.endpoint
        kwargs: dict[str, Any] = dict(autoreconnect=False)
        if ep.transport is Transport.TCP_OUT:
            kwargs["retries"] = 0
        elif ep.transport is Transport.SERIAL:
            kwargs["baud"] = ep.baud
        try:
            conn = mavutil().mavlink_connection(ep.device, **kwargs)
        except Exception as exc:  # refused, unreachable, no such device: try again later
            self.counters["open_failed"] += 1
            reason = getattr(exc, "strerror", None) or exc
            self.note_once(
                "open_failed", f"gcs {ep.text}: cannot open it ({reason}); retrying every {self.reopen_s:g} s"
            )
            return

        def dead(*_a, **_k):  # pymavlink would print and reconnect in place; we reopen it ourselves
            conn.portdead = True

        conn.handle_eof = conn.handle_disconnect = dead
        self._conn = conn
        self._backlog = bytearray()
        self.counters["opened"] += 1

    def _close_conn(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:
                pass

    def _send_waiting(self) -> None:
        """The vehicle's waiting messages, packed into datagrams (or the TCP stream) of at most
        MAX_DATAGRAM_BYTES."""
        conn = self._conn
        chunk: list[bytes] = []
        size = 0
        while self._to_gcs:
            buf = self._to_gcs.popleft()
            if size + len(buf) > MAX_DATAGRAM_BYTES and chunk:
                self._write(conn, b"".join(chunk))
                chunk, size = [], 0
            chunk.append(buf)
            size += len(buf)
            self.counters["to_gcs"] += 1
        if chunk:
            self._write(conn, b"".join(chunk))
        self._pump(conn)
        if getattr(conn, "portdead", False):
            raise ConnectionError("the GCS closed the connection")

    def _write(self, conn: Any, data: bytes) -> None:
        """A datagram, or whole frames onto the TCP backlog (a non-blocking TCP send may take part
        of a frame: pymavlink's write would then lose the rest and the GCS see a broken frame)."""
        port = getattr(conn, "port", None)
        if not isinstance(port, socket.socket) or port.type != socket.SOCK_STREAM:
            conn.write(data)
            return
        if len(self._backlog) + len(data) > MAX_TCP_BACKLOG:
            self.counters["dropped_slow_gcs"] += 1
            return
        self._backlog += data

    def _pump(self, conn: Any) -> None:
        port = getattr(conn, "port", None)
        if not self._backlog or not isinstance(port, socket.socket):
            return
        try:
            n = port.send(self._backlog)
            del self._backlog[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            if exc.errno in (errno.ECONNRESET, errno.EPIPE):
                conn.portdead = True
            else:
                raise

    def _read(self) -> None:
        conn = self._conn
        fd = getattr(conn, "fd", None)
        if fd is not None:
            select.select([fd], [], [], POLL_S)
        else:
            time.sleep(POLL_S)
        for _ in range(1000):
            msg = conn.recv_msg()
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            self.counters["from_gcs"] += 1
            if len(self._from_gcs) >= FROM_GCS_MESSAGES:
                self.counters["dropped_from_gcs"] += 1
                continue
            self._from_gcs.append(msg)
