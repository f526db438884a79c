"""The vehicle's geofence: the items of MAV_MISSION_TYPE_FENCE as PX4 and ArduPilot keep them, the
mission protocol that uploads, downloads and clears them, and the breach watch that hands each new
breach to the personality's rules (PX4: GF_*; ArduPilot: FENCE_*; `fence_rules` of each).

Protocol (the vehicle's side of mavlink.io's Mission Protocol, for the fence type):
- upload: MISSION_COUNT(n) -> MISSION_REQUEST_INT(0..n-1), each answered by MISSION_ITEM_INT; an
  item out of sequence is asked for again; an item either autopilot refuses ends the transfer with
  MISSION_ACK and its error (a command that is not a fence item: MAV_MISSION_UNSUPPORTED; a frame
  that is not global: MAV_MISSION_UNSUPPORTED_FRAME; a latitude / longitude out of range:
  MAV_MISSION_INVALID_PARAM5_X / 6_Y; a polygon whose vertices disagree on their count (param1) or
  have fewer than 3: MAV_MISSION_INVALID_PARAM1; more than MAX_ITEMS: MAV_MISSION_NO_SPACE at the
  count). The new fence replaces the old one only once the whole upload is valid (both
  autopilots keep the stored fence until then), and the last item is answered MISSION_ACK
  ACCEPTED. MISSION_COUNT 0 clears it.
- download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT, a
  seq beyond the count MISSION_ACK MAV_MISSION_INVALID_SEQUENCE.
- MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED.
Other mission types (this vehicle flies no missions): an upload is MAV_MISSION_UNSUPPORTED, a
download an empty list, a clear ACCEPTED.

The fence is stored geodetic (1e-7 deg) and turned into the local ENU frame about the vehicle's
local origin (`sim.home.Home`), where the breach watch reads it. Upload timeouts are not modelled.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Vec3
from offboard.conversions import frames
from sim.home import Home

MAX_ITEMS = 64  # this vehicle's storage (ArduPilot's depends on the board's storage, PX4's on dataman)
DEG_E7 = 1e-7
POLYGON_COMMANDS = (mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
CIRCLE_COMMANDS = (mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
FENCE_COMMANDS = (*POLYGON_COMMANDS, *CIRCLE_COMMANDS, mav.MAV_CMD_NAV_FENCE_RETURN_POINT)
GLOBAL_FRAMES = (
    mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
INCLUSION = (mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION)
INT_FRAME = {
    mav.MAV_FRAME_GLOBAL: mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}

# breach kinds (what the rules name in their texts)
POLYGON = "polygon"
MAX_ALT = "max altitude"
MIN_ALT = "min altitude"
CIRCLE = "circle"


@dataclass(frozen=True, slots=True)
class Item:
    """One stored fence item as MISSION_ITEM_INT carries it."""

    command: int
    frame: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int  # lat, 1e-7 deg
    y: int  # lon, 1e-7 deg
    z: float


@dataclass(frozen=True)
class Region:
    """A polygon (vertices ENU m, x/y) or a circle (centre, radius) that is inside or outside."""

    inclusion: bool
    vertices_enu_m: tuple[tuple[float, float], ...] = ()
    centre_enu_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.0

    def contains(self, x: float, y: float) -> bool:
        if not self.vertices_enu_m:
            return math.hypot(x - self.centre_enu_m[0], y - self.centre_enu_m[1]) < self.radius_m
        return point_in_polygon(x, y, self.vertices_enu_m)


def point_in_polygon(x: float, y: float, vertices: tuple[tuple[float, float], ...]) -> bool:
    """Even-odd ray casting (a point on an edge may go either way: metres matter, not microns)."""
    inside = False
    n = len(vertices)
    for i in range(n):
        (x1, y1), (x2, y2) = vertices[i], vertices[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def item_error(it: Item) -> int | None:
    """The MAV_MISSION_RESULT either autopilot answers an unacceptable fence item with, or None."""
    if it.command not in FENCE_COMMANDS:
        return mav.MAV_MISSION_UNSUPPORTED
    if it.frame not in GLOBAL_FRAMES:
        return mav.MAV_MISSION_UNSUPPORTED_FRAME
    if not -90e7 <= it.x <= 90e7:
        return mav.MAV_MISSION_INVALID_PARAM5_X
    if not -180e7 <= it.y <= 180e7:
        return mav.MAV_MISSION_INVALID_PARAM6_Y
    if it.command in CIRCLE_COMMANDS and not (math.isfinite(it.param1) and it.param1 > 0):
        return mav.MAV_MISSION_INVALID_PARAM1
    return None


def regions_of(items: list[Item], home: Home) -> list[Region] | int:
    """The items as regions in the local ENU frame, or the MAV_MISSION_RESULT refusing them (a
    polygon's vertices carry its vertex count in param1; consecutive vertices make one polygon)."""
    ref = (home.lat_deg, home.lon_deg, home.origin_alt_m)  # sim.home: the local origin's geodetic position

    def enu(it: Item) -> tuple[float, float]:
        n, e, _ = frames.local_ned_from_geodetic((it.x * DEG_E7, it.y * DEG_E7, 0.0), ref, (0.0, 0.0, 0.0))
        return (e, n)

    regions: list[Region] = []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in CIRCLE_COMMANDS:
            regions.append(Region(it.command in INCLUSION, centre_enu_m=enu(it), radius_m=it.param1))
            i += 1
            continue
        if it.command not in POLYGON_COMMANDS:  # the return point: no region
            i += 1
            continue
        count = int(it.param1) if math.isfinite(it.param1) else 0
        group = items[i : i + count]
        if count < 3 or len(group) < count or any(g.command != it.command or g.param1 != it.param1 for g in group):
            return mav.MAV_MISSION_INVALID_PARAM1
        regions.append(Region(it.command in INCLUSION, tuple(enu(g) for g in group)))
        i += count
    return regions


def outside(regions: list[Region], pos_enu_m: Vec3) -> bool:
    """Outside the fence's area: outside any inclusion region, or inside an exclusion one."""
    x, y = pos_enu_m[0], pos_enu_m[1]
    return any(r.contains(x, y) != r.inclusion for r in regions)


class FenceRules(Protocol):
    """A personality's fence: which breaches the position makes, and what a new breach does."""

    def breaches(self, v: Any, fence: Fence, pos_enu_m: Vec3) -> frozenset[str]: ...
    def on_breach(self, v: Any, fence: Fence, new: frozenset[str]) -> Any: ...  # a sim.personality.Decision
    def on_cleared(self, v: Any, fence: Fence) -> Any: ...  # a sim.personality.Decision
    def read_back(self, it: Item, seq: int) -> ReadBack:
        """How a stored item is sent back on download: its frame, current and autocontinue flags."""
        ...


@dataclass(frozen=True)
class ReadBack:
    frame: int
    current: int
    autocontinue: int


def as_ardupilot_stores(it: Item, seq: int) -> ReadBack:
    """ArduPilot's download (checked on ArduCopter SITL 4.7.0-dev with MAV_FRAME_GLOBAL vertices):
    the frame as sent, no item current, none autocontinue."""
    return ReadBack(it.frame, 0, 0)


def as_px4_stores(it: Item, seq: int) -> ReadBack:
    """PX4's download (recorded on PX4 SIH): the frame as its *_INT variant, the first item current,
    none autocontinue."""
    return ReadBack(INT_FRAME.get(it.frame, it.frame), int(seq == 0), 0)


@dataclass
class _Upload:
    count: int
    source: tuple[int, int]
    items: list[Item] = field(default_factory=list)


class Fence:
    """The stored fence, its protocol (`handle`) and the breach watch (`check`)."""

    def __init__(
        self,
        send: Callable[[Any], None],
        home: Callable[[], Home],
        counters: Counter[str],
        read_back: Callable[[Item, int], ReadBack] = as_ardupilot_stores,
    ):
        self._send = send
        self._read_back = read_back
        self._home = home
        self.counters = counters
        self.items: list[Item] = []
        self.regions: list[Region] = []
        self.breached: frozenset[str] = frozenset()
        self.rule_state: dict[str, Any] = {}  # what a personality's rules remember between checks
        self._upload: _Upload | None = None

    # ---- protocol ---------------------------------------------------------------------------
    def handle(self, m: Any) -> None:
        kind = m.get_type()
        self.counters[f"mission:{kind}"] += 1
        src = (m.get_srcSystem(), m.get_srcComponent())
        mtype = getattr(m, "mission_type", mav.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_ACK":
            return  # the end of a download (nothing to do), or a client's own refusal
        if mtype != mav.MAV_MISSION_TYPE_FENCE:
            self._other_type(kind, mtype, src)
        elif kind == "MISSION_COUNT":
            self._count(m.count, src)
        elif kind == "MISSION_ITEM_INT":
            self._item(m, src)
        elif kind == "MISSION_REQUEST_LIST":
            self._send(mav.MAVLink_mission_count_message(src[0], src[1], len(self.items), mtype))
        elif kind == "MISSION_REQUEST_INT":
            self._request(m.seq, src)
        elif kind == "MISSION_CLEAR_ALL":
            self._store([], src)

    def _ack(self, src: tuple[int, int], result: int, mtype: int = mav.MAV_MISSION_TYPE_FENCE) -> None:
        self._send(mav.MAVLink_mission_ack_message(src[0], src[1], result, mtype))

    def _other_type(self, kind: str, mtype: int, src: tuple[int, int]) -> None:
        if kind == "MISSION_REQUEST_LIST":
            self._send(mav.MAVLink_mission_count_message(src[0], src[1], 0, mtype))
        elif kind == "MISSION_CLEAR_ALL":
            self._ack(src, mav.MAV_MISSION_ACCEPTED, mtype)
        elif kind == "MISSION_COUNT":
            self._ack(src, mav.MAV_MISSION_UNSUPPORTED, mtype)

    def _count(self, count: int, src: tuple[int, int]) -> None:
        if count > MAX_ITEMS:
            self._upload = None
            self._ack(src, mav.MAV_MISSION_NO_SPACE)
        elif count == 0:
            self._upload = None
            self._store([], src)
        else:
            self._upload = _Upload(count, src)
            self._ask(0, src)

    def _ask(self, seq: int, src: tuple[int, int]) -> None:
        self._send(mav.MAVLink_mission_request_int_message(src[0], src[1], seq, mav.MAV_MISSION_TYPE_FENCE))

    def _item(self, m: Any, src: tuple[int, int]) -> None:
        up = self._upload
        if up is None:
            self._ack(src, mav.MAV_MISSION_INVALID_SEQUENCE)  # no upload in progress
            return
        if m.seq != len(up.items):
            self.counters["mission_item_out_of_sequence"] += 1
            self._ask(len(up.items), src)
            return
        it = Item(m.command, m.frame, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
        error = item_error(it)
        if error is not None:
            self._upload = None
            self._ack(src, error)
            return
        up.items.append(it)
        if len(up.items) < up.count:
            self._ask(len(up.items), src)
            return
        self._upload = None
        self._store(up.items, src)

    def _store(self, items: list[Item], src: tuple[int, int]) -> None:
        regions = regions_of(items, self._home())
        if isinstance(regions, int):
            self._ack(src, regions)
            return
        self.items, self.regions = list(items), regions
        self.breached = frozenset()
        self.counters["fence_stored"] += 1
        self._ack(src, mav.MAV_MISSION_ACCEPTED)

    def _request(self, seq: int, src: tuple[int, int]) -> None:
        if not 0 <= seq < len(self.items):
            self._ack(src, mav.MAV_MISSION_INVALID_SEQUENCE)
            return
        it = self.items[seq]
        back = self._read_back(it, seq)
        self._send(
            mav.MAVLink_mission_item_int_message(
                src[0],
                src[1],
                seq,
                back.frame,
                it.command,
                back.current,
                back.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                mav.MAV_MISSION_TYPE_FENCE,
            )  # fmt: skip
        )

    # ---- breaches ---------------------------------------------------------------------------
    def check(self, v: Any, rules: FenceRules, pos_enu_m: Vec3) -> Any | None:
        """The personality's Decision on a new breach (or on one cleared), None otherwise."""
        now = rules.breaches(v, self, pos_enu_m)
        new, before = now - self.breached, self.breached
        self.breached = now
        if new:
            self.counters["fence_breach"] += 1
            return rules.on_breach(v, self, new)
        if before and not now:
            return rules.on_cleared(v, self)
        return None


def names(breaches: frozenset[str]) -> str:
    order = (MAX_ALT, CIRCLE, POLYGON, MIN_ALT)
    return ", ".join(b for b in order if b in breaches)
