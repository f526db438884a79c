"""SET_POSITION_TARGET_LOCAL_NED encoding: the reference as the autopilot's own position target
(the baseline of `offboard fly --baseline position`: the autopilot's position controller flies it).

The reference (scenario frame, world ENU) is moved into the vehicle's local frame by the plan's
origin and converted with `offboard.conversions.frames`: position, velocity and acceleration ENU -> NED, yaw
(from east counter-clockwise) -> heading (from north clockwise). Frame MAV_FRAME_LOCAL_NED;
type_mask (POSITION_TARGET_TYPEMASK) ignores only the yaw rate, so position, velocity and
acceleration feed-forward and the yaw are all used (the recorded `native-*` flights were flown
this way: PX4 in OFFBOARD, ArduPilot in GUIDED). Nothing non-finite is ever encoded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Vec3, is_finite
from offboard.control.types import ReferenceSample
from offboard.conversions import frames

# position, velocity, acceleration and yaw used; yaw rate ignored; FORCE_SET clear (afx..afz are
# accelerations, not forces)
TYPE_MASK_POS_VEL_ACC_YAW = mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
COORDINATE_FRAME = mav.MAV_FRAME_LOCAL_NED


class InvalidPositionTargetError(ValueError):
    """A position target that must not be sent (non-finite)."""


@dataclass(frozen=True, slots=True)
class PositionTargetSetpoint:
    """What goes into SET_POSITION_TARGET_LOCAL_NED: the vehicle's local NED frame, m, m/s,
    m/s^2; yaw_ned_rad: heading from north, clockwise, wrapped to (-pi, pi]."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3
    yaw_ned_rad: float
    type_mask: int = TYPE_MASK_POS_VEL_ACC_YAW


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def position_target_of(ref: ReferenceSample, origin_enu_m: Vec3) -> PositionTargetSetpoint:
    """The target for a reference sample of the scenario frame whose origin is at `origin_enu_m`
    in the vehicle's local ENU frame; raises InvalidPositionTargetError on anything non-finite."""
    values = (*ref.pos_enu_m, *ref.vel_enu_m_s, *ref.acc_enu_m_s2, ref.yaw_enu_rad, *origin_enu_m)
    if not is_finite(values):
        raise InvalidPositionTargetError(f"non-finite reference {ref} (origin {origin_enu_m})")
    return PositionTargetSetpoint(
        frames.ned_from_enu(_add(ref.pos_enu_m, origin_enu_m)),
        frames.ned_from_enu(ref.vel_enu_m_s),
        frames.ned_from_enu(ref.acc_enu_m_s2),
        frames.yaw_ned_from_enu(ref.yaw_enu_rad),
    )


def hold_target(pos_enu_m: Vec3, yaw_enu_rad: float) -> PositionTargetSetpoint:
    """Stay where you are (local ENU position, heading): what streams before the flight."""
    return position_target_of(ReferenceSample(pos_enu_m, yaw_enu_rad=yaw_enu_rad), (0.0, 0.0, 0.0))


def reference_of(sp: PositionTargetSetpoint, origin_enu_m: Vec3) -> ReferenceSample:
    """The inverse of `position_target_of` (scenario frame ENU; the yaw wrapped): for the tests
    and for reading a target back."""
    p = frames.enu_from_ned(sp.pos_ned_m)
    return ReferenceSample(
        (p[0] - origin_enu_m[0], p[1] - origin_enu_m[1], p[2] - origin_enu_m[2]),
        frames.enu_from_ned(sp.vel_ned_m_s),
        frames.enu_from_ned(sp.acc_ned_m_s2),
        frames.yaw_enu_from_ned(sp.yaw_ned_rad),
    )


def encode(mav_obj, sp: PositionTargetSetpoint, target_system: int, target_component: int, time_boot_ms: int):
    """A pymavlink SET_POSITION_TARGET_LOCAL_NED message for `sp` (mav_obj: a pymavlink MAVLink)."""
    values = (*sp.pos_ned_m, *sp.vel_ned_m_s, *sp.acc_ned_m_s2, sp.yaw_ned_rad)
    if not all(math.isfinite(v) for v in values):
        raise InvalidPositionTargetError(f"non-finite position target {sp}")
    p, v, a = sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2
    return mav_obj.set_position_target_local_ned_encode(
        int(time_boot_ms) & 0xFFFFFFFF,
        target_system,
        target_component,
        COORDINATE_FRAME,
        sp.type_mask,
        *(float(x) for x in (*p, *v, *a)),
        float(sp.yaw_ned_rad),
        0.0,
    )
