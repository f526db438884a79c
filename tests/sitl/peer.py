"""A second MAVLink client of a running SITL (a ground station, a watcher), with pymavlink only:
it records the vehicle's heartbeats (mode, armed), its local position and its STATUSTEXTs as it
reads, reads and sets parameters, switches modes and downloads the fence. Single-threaded: every
wait pumps the link (`pump`), so a test can watch a flight while it polls the runner's process.

Test support: shares nothing with `offboard`.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

M = mavutil.mavlink
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED
FENCE = M.MAV_MISSION_TYPE_FENCE
INT_TYPES = (
    M.MAV_PARAM_TYPE_INT8,
    M.MAV_PARAM_TYPE_INT16,
    M.MAV_PARAM_TYPE_INT32,
    M.MAV_PARAM_TYPE_UINT8,
    M.MAV_PARAM_TYPE_UINT16,
    M.MAV_PARAM_TYPE_UINT32,
)

PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
PX4_AUTO = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET"}
PX4_SET = {"AUTO.LOITER": (4, 3), "AUTO.LAND": (4, 6), "AUTO.RTL": (4, 5), "POSCTL": (3, 0), "OFFBOARD": (6, 0)}
AP_MODES = {v: k for k, v in mavutil.mode_mapping_acm.items()}  # ArduCopter: 4 GUIDED, 5 LOITER, 9 LAND, ...
AP_MODES[20] = "GUIDED_NOGPS"
AP_NUMBERS = {name: number for number, name in mavutil.mode_mapping_acm.items()} | {"GUIDED_NOGPS": 20}


def mode_name(kind: str, hb) -> str:
    """The vehicle's mode as PX4 / ArduPilot name it (PX4: "AUTO.LOITER", "OFFBOARD", ...)."""
    cm = hb.custom_mode
    if kind == "px4":
        main, sub = (cm >> 16) & 0xFF, (cm >> 24) & 0xFF
        name = PX4_MAIN.get(main, f"main{main}")
        return f"AUTO.{PX4_AUTO.get(sub, sub)}" if main == 4 else name
    return mavutil.mode_mapping_acm.get(cm, AP_MODES.get(cm, f"mode{cm}"))


@dataclass
class Sample:
    t: float  # time.monotonic() at receipt
    z_up_m: float  # -LOCAL_POSITION_NED.z
    vz_up_m_s: float
    x: float
    y: float


@dataclass
class Beat:
    t: float
    mode: str
    armed: bool


@dataclass
class SecondLink:
    kind: str  # "px4" | "ardupilot"
    url: str
    sysid: int
    source_system: int = 250
    signing_key: bytes | None = None
    beats: list[Beat] = field(default_factory=list)
    positions: list[Sample] = field(default_factory=list)
    texts: list[tuple[float, str]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    last: dict = field(default_factory=dict)  # the newest message of each type
    landed_states: list[tuple[float, int]] = field(default_factory=list)  # EXTENDED_SYS_STATE.landed_state
    conn: object = None
    _last_hb_sent: float = 0.0

    def __repr__(self) -> str:
        return f"SecondLink({self.url}, sysid {self.sysid}, mode {self.mode}, armed {self.armed})"

    def open(self, timeout_s: float = 15.0) -> SecondLink:
        """Connect; on PX4's UDP GCS link, heartbeats first so that PX4 sends to us. Waits for a
        heartbeat of the vehicle (its autopilot component)."""
        self.conn = mavutil.mavlink_connection(self.url, source_system=self.source_system, source_component=190)
        if self.signing_key is not None:
            self.conn.setup_signing(self.signing_key, sign_outgoing=True, allow_unsigned_callback=lambda *_: False)
        if self.wait(lambda: bool(self.beats), timeout_s) is None:
            raise TimeoutError(f"second link {self.url}: no heartbeat from sysid {self.sysid} in {timeout_s:.0f} s")
        if self.kind == "ardupilot" and not self.url.startswith("udpin"):
            # ArduPilot streams nothing but HEARTBEAT until asked; its rates are this link's own
            self.stream(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0)
            self.stream(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0)
        return self

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
            self.conn = None

    # ---- reading ----

    def heartbeat_out(self) -> None:
        now = time.monotonic()
        if now - self._last_hb_sent >= 1.0:
            self._last_hb_sent = now
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def pump(self, timeout_s: float = 0.05, most: int = 5000):
        """Read everything that has arrived (waiting up to timeout_s for the first message);
        record it. Returns the messages of our vehicle that were read. (pymavlink's recv_match
        with a timeout of 0 returns before reading: the reads after the first are non-blocking
        without a timeout.)"""
        self.heartbeat_out()
        out = []
        wait = timeout_s > 0
        for _ in range(most):
            msg = self.conn.recv_match(blocking=True, timeout=timeout_s) if wait else self.conn.recv_match()
            wait = False
            if msg is None:
                break
            if msg.get_srcSystem() != self.sysid or msg.get_type() == "BAD_DATA":
                continue
            self._record(msg)
            out.append(msg)
        return out

    def _record(self, msg) -> None:
        now, kind = time.monotonic(), msg.get_type()
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.type != M.MAV_TYPE_GCS:
            self.beats.append(Beat(now, mode_name(self.kind, msg), bool(msg.base_mode & ARMED)))
        elif kind == "LOCAL_POSITION_NED":
            self.positions.append(Sample(now, -msg.z, -msg.vz, msg.y, msg.x))
        elif kind == "STATUSTEXT":
            self.texts.append((now, msg.text))
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_states.append((now, msg.landed_state))
        self.last[kind] = msg

    def wait(self, cond: Callable[[], object], timeout_s: float, tick: Callable[[], None] | None = None):
        """Pump until cond() is truthy (returned) or timeout_s passes (None)."""
        end = time.monotonic() + timeout_s
        while True:
            value = cond()
            if value:
                return value
            if time.monotonic() >= end:
                return None
            self.pump(0.05)
            if tick is not None:
                tick()

    def recv(self, kind: str, timeout_s: float, cond: Callable | None = None):
        """The next message of `kind` (meeting cond) read from now on, or None."""
        got: list = []

        def seen():
            return got[0] if got else None

        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not got:
            for msg in self.pump(0.05):
                if msg.get_type() == kind and (cond is None or cond(msg)):
                    got.append(msg)
                    break
        return seen()

    # ---- state ----

    @property
    def mode(self) -> str | None:
        return self.beats[-1].mode if self.beats else None

    @property
    def armed(self) -> bool | None:
        return self.beats[-1].armed if self.beats else None

    def modes_seen(self, since: float = 0.0, armed_only: bool = False) -> list[str]:
        """The modes the heartbeats showed from `since` on, each change once (armed_only: while
        armed; PX4 shows the mode it was asked for again once a failsafe has disarmed it)."""
        out: list[str] = []
        for b in self.beats:
            if armed_only and not b.armed:
                continue
            if b.t >= since and (not out or out[-1] != b.mode):
                out.append(b.mode)
        return out

    def stream(self, msg_id: int, hz: float) -> None:
        """SET_MESSAGE_INTERVAL on this link (each link has its own rates)."""
        self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz, wait_ack=False)

    # ---- commands ----

    def command(self, cmd: int, *params: float, wait_ack: bool = True, timeout_s: float = 3.0):
        p = (list(params) + [0.0] * 7)[:7]
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        if not wait_ack:
            return None
        return self.recv("COMMAND_ACK", timeout_s, lambda m: m.command == cmd)

    def set_mode(self, name: str, timeout_s: float = 3.0):
        """MAV_CMD_DO_SET_MODE to a PX4 ("AUTO.LOITER") or ArduCopter ("LOITER") mode; its ACK."""
        if self.kind == "px4":
            main, sub = PX4_SET[name]
            return self.command(
                M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, timeout_s=timeout_s
            )
        number = AP_NUMBERS[name]
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number, timeout_s=timeout_s)

    def param_msg(self, name: str, timeout_s: float = 3.0, tries: int = 3):
        """The vehicle's PARAM_VALUE for `name` (PARAM_REQUEST_READ), None when it does not answer
        (no such parameter)."""
        for _ in range(tries):
            self.conn.mav.param_request_read_send(self.sysid, 1, name.encode(), -1)
            msg = self.recv("PARAM_VALUE", timeout_s / tries, lambda m: m.param_id == name)
            if msg is not None:
                return msg
        return None

    def param(self, name: str, timeout_s: float = 3.0) -> float | None:
        msg = self.param_msg(name, timeout_s)
        return None if msg is None else self._param_value(msg)

    def _param_value(self, msg) -> float:
        """PX4 sends integer parameters as their bytes in the float field (MAVLink's "bytewise"
        encoding); ArduPilot casts them to float."""
        if self.kind == "px4" and msg.param_type in INT_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
        return float(msg.param_value)

    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> float | None:
        """PARAM_SET with the parameter's own type (read first); the echoed value, or None."""
        current = self.param_msg(name, timeout_s)
        if current is None:
            return None
        wire = float(value)
        if self.kind == "px4" and current.param_type in INT_TYPES:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        self.conn.mav.param_set_send(self.sysid, 1, name.encode(), wire, current.param_type)
        msg = self.recv("PARAM_VALUE", timeout_s, lambda m: m.param_id == name)
        return None if msg is None else self._param_value(msg)

    def fence_items(self, timeout_s: float = 5.0) -> list | None:
        """The vehicle's fence (mission protocol, mission_type FENCE): its MISSION_ITEM_INTs, or
        None when the download did not complete."""
        self.conn.mav.mission_request_list_send(self.sysid, 1, FENCE)
        count = self.recv("MISSION_COUNT", timeout_s, lambda m: m.mission_type == FENCE)
        if count is None:
            return None
        items = []
        for seq in range(count.count):
            item = None
            for _ in range(3):
                self.conn.mav.mission_request_int_send(self.sysid, 1, seq, FENCE)
                item = self.recv("MISSION_ITEM_INT", timeout_s / 3, lambda m, s=seq: m.seq == s)
                if item is not None:
                    break
            if item is None:
                return None
            items.append(item)
        self.conn.mav.mission_ack_send(self.sysid, 1, M.MAV_MISSION_ACCEPTED, FENCE)
        return items
