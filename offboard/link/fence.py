"""The box as each autopilot's own geofence: what is uploaded, through which parameters, and what
the autopilot cannot express.

                 PX4 (Navigator's geofence)                 ArduPilot Copter (AC_Fence)
horizontal       inclusion polygon (MAV_MISSION_TYPE_FENCE,  the same polygon, with FENCE_TYPE bit 2
                 MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION)
ceiling          GF_MAX_VER_DIST: height above home          FENCE_ALT_MAX above home (FENCE_TYPE bit 0)
floor            none: PX4 has no minimum altitude           FENCE_ALT_MIN above home (bit 3), active once
                                                             FENCE_MARGIN above it, off while landing
on / off         always on with items and GF_ACTION != 0     FENCE_ENABLE = 1
action  hold     GF_ACTION 2 (Hold: AUTO.LOITER)             FENCE_ACTION 4 (Brake, or Land without GPS)
        land     GF_ACTION 5 (Land: AUTO.LAND)               FENCE_ACTION 2 (always Land)

Both autopilots ignore the vertices' altitude (the polygon is 2-D) and check the fence on their
position estimate. The polygon's corners are the box's horizontal corners, from the local ENU
frame to lat / lon through HOME_POSITION's global / local pair (the local origin itself is not
sent); the altitudes are relative to home, which is where the vehicle armed.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Vec3
from offboard.conversions import frames
from offboard.link.autopilot import Autopilot, AutopilotKind
from offboard.link.mission import MissionItem

HomePair = tuple[float, float, float, float, float, float]  # lat deg, lon deg, alt m AMSL, x, y, z m NED
DEG_E7 = 1e7

PX4_GF_ACTION_HOLD, PX4_GF_ACTION_LAND = 2, 5  # GF_ACTION: Hold mode, Land mode (PX4 geofence_params.c)
# ArduPilot Copter's FENCE_ACTION values (AC_Fence.cpp); its FENCE_TYPE bits are MAVLink's FENCE_TYPE
AP_FENCE_ACTION_ALWAYS_LAND, AP_FENCE_ACTION_BRAKE_OR_LAND = 2, 4

_F, _I32, _I8 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_INT8
# the parameters the runner reads (and restores where it changed them), with their MAV_PARAM_TYPE
FENCE_PARAMS: dict[AutopilotKind, dict[str, int]] = {
    AutopilotKind.PX4: {"GF_ACTION": _I32, "GF_MAX_VER_DIST": _F, "GF_MAX_HOR_DIST": _F},
    AutopilotKind.ARDUPILOT: {
        "FENCE_ENABLE": _I8,
        "FENCE_TYPE": _I8,
        "FENCE_ACTION": _I8,
        "FENCE_ALT_MAX": _F,
        "FENCE_ALT_MIN": _F,
        "FENCE_MARGIN": _F,
    },
}


class FenceAction(str, Enum):
    HOLD = "hold"
    LAND = "land"


class FenceError(ValueError):
    """A box this autopilot's fence cannot hold (one line)."""


@dataclass(frozen=True)
class FenceBox:
    """The box the fence holds, in the vehicle's local ENU frame (m), already widened."""

    lower_enu_m: Vec3
    upper_enu_m: Vec3

    def widened(self, margin_m: float) -> FenceBox:
        lo, hi = self.lower_enu_m, self.upper_enu_m
        return FenceBox(
            (lo[0] - margin_m, lo[1] - margin_m, lo[2] - margin_m),
            (hi[0] + margin_m, hi[1] + margin_m, hi[2] + margin_m),
        )

    def corners_enu_m(self) -> tuple[tuple[float, float], ...]:
        """The horizontal corners, counter-clockwise seen from above (ENU)."""
        (x0, y0, _), (x1, y1, _) = self.lower_enu_m, self.upper_enu_m
        return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


@dataclass(frozen=True)
class FenceSetup:
    """What goes to the vehicle: the fence items, the parameters (name -> value), and what the
    autopilot cannot express of the box (for the log and the summary)."""

    items: tuple[MissionItem, ...]
    params: dict[str, float]
    not_expressed: tuple[str, ...]


def polygon_items(box: FenceBox, home: HomePair) -> tuple[MissionItem, ...]:
    """The box's horizontal corners as one inclusion polygon (lat / lon in 1e-7 deg)."""
    corners = box.corners_enu_m()
    items = []
    for e, n in corners:
        lat, lon, _ = frames.geodetic_from_local_ned((n, e, 0.0), home[:3], home[3:])
        items.append(
            MissionItem(
                mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                mav.MAV_FRAME_GLOBAL,
                param1=float(len(corners)),
                x=int(round(lat * DEG_E7)),
                y=int(round(lon * DEG_E7)),
            )
        )
    return tuple(items)


def polygon_enu_m(items: tuple[MissionItem, ...] | list[MissionItem], home: HomePair) -> list[tuple[float, float]]:
    """The vertices of fence items back in the local ENU frame (x east, y north), m."""
    out = []
    for it in items:
        n, e, _ = frames.local_ned_from_geodetic((it.x / DEG_E7, it.y / DEG_E7, home[2]), home[:3], home[3:])
        out.append((e, n))
    return out


def fence_setup(ap: Autopilot, box: FenceBox, home: HomePair, action: FenceAction, margin_m: float) -> FenceSetup:
    """The items and parameters that make `box` (local ENU, widened) the autopilot's fence."""
    home_up_m = -home[5]  # home's local z, ENU up
    ceiling_m = box.upper_enu_m[2] - home_up_m
    floor_m = box.lower_enu_m[2] - home_up_m
    if ceiling_m <= 0:
        raise FenceError(f"the box's top is {ceiling_m:.2f} m above home: a fence ceiling must be above home")
    items = polygon_items(box, home)
    if ap.kind is AutopilotKind.PX4:
        params = {
            "GF_ACTION": float(PX4_GF_ACTION_HOLD if action is FenceAction.HOLD else PX4_GF_ACTION_LAND),
            "GF_MAX_VER_DIST": ceiling_m,
        }
        missing = (f"the floor ({floor_m:+.2f} m above home): PX4's geofence has no minimum altitude",)
        return FenceSetup(items, params, missing)
    params = {
        "FENCE_TYPE": float(mav.FENCE_TYPE_ALT_MAX | mav.FENCE_TYPE_POLYGON | mav.FENCE_TYPE_ALT_MIN),
        "FENCE_ALT_MAX": ceiling_m,
        "FENCE_ALT_MIN": floor_m,
        "FENCE_MARGIN": margin_m,
        "FENCE_ACTION": float(
            AP_FENCE_ACTION_BRAKE_OR_LAND if action is FenceAction.HOLD else AP_FENCE_ACTION_ALWAYS_LAND
        ),
        "FENCE_ENABLE": 1.0,  # last: the fence goes live once it is complete
    }
    missing = (
        "the floor until the vehicle has climbed FENCE_MARGIN above it (AC_Fence enables the minimum "
        "altitude only then, and disables it while landing)",
    )
    return FenceSetup(items, params, missing)


# MAVLink's *_INT frames name the same datum as the plain ones (the integer encoding is the
# message's, MISSION_ITEM_INT); PX4 stores a vertex sent with MAV_FRAME_GLOBAL and reads it back
# as MAV_FRAME_GLOBAL_INT (recorded on PX4 SIH, tests/data/px4-sih/runner-fence-refused)
SAME_DATUM = {
    mav.MAV_FRAME_GLOBAL_INT: mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
# how far a stored vertex may read back from the one sent, 1e-7 deg (~1 cm): PX4 keeps vertices as
# doubles in degrees, so x * 1e-7 and back may round to the neighbouring integer
VERTEX_TOLERANCE_E7 = 1


def same_datum(frame: int) -> int:
    return SAME_DATUM.get(frame, frame)


def items_differ(sent: tuple[MissionItem, ...] | list[MissionItem], got: list[MissionItem]) -> str | None:
    """Why the fence read back is not the one sent (None: the same as the autopilot stores it: the
    command and vertex count, the frame's datum, the vertex within VERTEX_TOLERANCE_E7). The
    `current` and `autocontinue` flags are not compared: PX4 reads its first item back as current
    and none as autocontinue, which a fence does not use."""
    if len(sent) != len(got):
        return f"{len(got)} items read back, {len(sent)} sent"
    for i, (a, b) in enumerate(zip(sent, got, strict=True)):
        same = (a.command, same_datum(a.frame), a.param1) == (b.command, same_datum(b.frame), b.param1)
        near = abs(a.x - b.x) <= VERTEX_TOLERANCE_E7 and abs(a.y - b.y) <= VERTEX_TOLERANCE_E7
        if not (same and near):
            return (
                f"item {i} read back as command {b.command} frame {b.frame} param1 {b.param1:g} "
                f"lat {b.x * 1e-7:.7f} lon {b.y * 1e-7:.7f}, sent command {a.command} frame {a.frame} "
                f"param1 {a.param1:g} lat {a.x * 1e-7:.7f} lon {a.y * 1e-7:.7f}"
            )
    return None
