"""Decoding a client's setpoints: SET_ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED into the
controller's frames (world ENU, body FLU), and the checks both personalities apply to them.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Mat3, Vec3, is_finite
from offboard.conversions.frames import R_enu_from_flu_of, flu_from_frd, matrix_from_quat_wxyz, yaw_enu_from_ned

# SET_ATTITUDE_TARGET type_mask bits (common.xml ATTITUDE_TARGET_TYPEMASK); THRUST_BODY_SET (32) is
# newer than the pymavlink dialect installed, so it is named here.
TYPEMASK_ROLL_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
TYPEMASK_PITCH_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
TYPEMASK_YAW_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
TYPEMASK_THRUST_BODY_SET = 32
TYPEMASK_THROTTLE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
TYPEMASK_ATTITUDE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
TYPEMASK_RATES_IGNORE = TYPEMASK_ROLL_RATE_IGNORE | TYPEMASK_PITCH_RATE_IGNORE | TYPEMASK_YAW_RATE_IGNORE

# ArduPilot's rule for a unit quaternion (Quaternion::is_unit_length): | |q|^2 - 1 | below this
ARDUPILOT_QUAT_UNIT_TOLERANCE = 1e-3

# body-rate feed-forward is limited like PX4's MC_ROLLRATE_MAX / MC_PITCHRATE_MAX (220 deg/s) and
# MC_YAWRATE_MAX (200 deg/s): a physical vehicle cannot be asked for more
MAX_RATE_FRD_RAD_S = (math.radians(220.0), math.radians(220.0), math.radians(200.0))


@dataclass(frozen=True)
class PositionTarget:
    """A decoded SET_POSITION_TARGET_LOCAL_NED in world ENU: per axis a position (m), velocity
    (m/s) and acceleration feed-forward (m/s^2), each None when the type_mask ignores it; yaw
    (ENU, rad) and yaw rate (rad/s, about up) likewise."""

    pos_enu_m: tuple
    vel_enu_m_s: tuple
    acc_enu_m_s2: tuple
    yaw_enu_rad: float | None
    yaw_rate_rad_s: float | None
    type_mask: int = 0

    @property
    def all_positions(self) -> bool:
        return all(p is not None for p in self.pos_enu_m)


@dataclass(frozen=True)
class ExternalSetpoint:
    """A decoded, accepted setpoint in the controller's frames.

    R_enu_from_flu_d: desired attitude, or None for rates only (attitude ignored);
    rate_flu_rad_s_d: the body rates as sent (zero on ignored axes): with an attitude the
    feed-forward, without one the rate setpoint;
    rate_feedforward_flu_rad_s: what of them the autopilot's attitude loop uses as feed-forward
    when an attitude is given, as its personality decides (PX4: the yaw rate only); None: all of
    `rate_flu_rad_s_d` (ArduPilot). `feedforward_flu_rad_s` is the one to fly;
    thrust_n: collective thrust, or None when `climb_rate_m_s` is the vertical demand (ArduPilot
    without GUID_OPTIONS bit 3). The wire values are kept for ATTITUDE_TARGET. With `position`
    set (a SET_POSITION_TARGET_LOCAL_NED), the other fields are unused; `lifts_off`: whether a
    position target that asks to go up lifts a landed vehicle (PX4) or the autopilot keeps a
    landed vehicle on the ground at idle under it (ArduPilot: ModeGuided's pos / posvelaccel
    control run only make_safe_ground_handling() while is_disarmed_or_landed()).
    """

    R_enu_from_flu_d: Mat3 | None
    rate_flu_rad_s_d: Vec3
    thrust_n: float | None
    climb_rate_m_s: float = 0.0
    thrust_norm: float = 0.0
    type_mask: int = 0
    received_us: int = 0
    position: PositionTarget | None = None  # flown by the hold controller
    rate_feedforward_flu_rad_s: Vec3 | None = None
    lifts_off: bool = True

    @property
    def feedforward_flu_rad_s(self) -> Vec3:
        """The body rates the inner loop flies with this setpoint (see the class docstring)."""
        ff = self.rate_feedforward_flu_rad_s
        return self.rate_flu_rad_s_d if ff is None or self.R_enu_from_flu_d is None else ff


def position_setpoint(target: PositionTarget, now_us: int, lifts_off: bool = True) -> ExternalSetpoint:
    return ExternalSetpoint(None, (0.0, 0.0, 0.0), None, 0.0, 0.0, 0, now_us, position=target, lifts_off=lifts_off)


def _pick(mask: int, values_ned, first_bit: int) -> tuple:
    """The ENU vector of three NED values, None where the mask ignores an axis."""
    out = [None if mask & (first_bit << i) else values_ned[i] for i in range(3)]
    if not is_finite(x for x in out if x is not None):
        raise ValueError
    return (out[1], out[0], None if out[2] is None else -out[2])  # NED -> ENU, per axis


def position_target_of(m) -> PositionTarget | str:
    """The PositionTarget of a SET_POSITION_TARGET_LOCAL_NED, or the reason it cannot be flown
    ('frame', 'force', 'non_finite', 'nothing'). Only MAV_FRAME_LOCAL_NED is flown."""
    if m.coordinate_frame != mav.MAV_FRAME_LOCAL_NED:
        return "frame"
    mask = int(m.type_mask)
    if mask & mav.POSITION_TARGET_TYPEMASK_FORCE_SET:
        return "force"
    try:
        pos = _pick(mask, (m.x, m.y, m.z), mav.POSITION_TARGET_TYPEMASK_X_IGNORE)
        vel = _pick(mask, (m.vx, m.vy, m.vz), mav.POSITION_TARGET_TYPEMASK_VX_IGNORE)
        acc = _pick(mask, (m.afx, m.afy, m.afz), mav.POSITION_TARGET_TYPEMASK_AX_IGNORE)
    except ValueError:
        return "non_finite"
    yaw = None if mask & mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE else m.yaw
    yaw_rate = None if mask & mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else m.yaw_rate
    if not is_finite(x for x in (yaw, yaw_rate) if x is not None):
        return "non_finite"
    if all(x is None for x in (*pos, *vel, *acc)) and yaw is None and yaw_rate is None:
        return "nothing"
    return PositionTarget(
        pos, vel, acc, None if yaw is None else yaw_enu_from_ned(yaw), None if yaw_rate is None else -yaw_rate, mask
    )


def quat_unit_ok(q) -> bool:
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    return math.isfinite(n2) and abs(n2 - 1.0) < ARDUPILOT_QUAT_UNIT_TOLERANCE


def thrust_body_of(msg) -> tuple[float, float, float]:
    """SET_ATTITUDE_TARGET's extension field thrust_body (float[3] after type_mask, payload bytes
    39..51), read from the raw frame because the installed dialect predates it. MAVLink 2
    truncates trailing zero bytes, so a short payload means zeros."""
    buf = bytes(msg.get_msgbuf() or b"")
    if len(buf) < 10 or buf[0] != mav.PROTOCOL_MARKER_V2:
        return (0.0, 0.0, 0.0)  # MAVLink 1 has no extensions
    payload = buf[10 : 10 + buf[1]]
    ext = payload[39:51]
    ext = ext + b"\x00" * (12 - len(ext))
    return struct.unpack("<fff", ext)


def external_attitude(q_wxyz, rates_frd, ignore_mask: int) -> tuple[Mat3 | None, Vec3]:
    """(R_enu_from_flu_d or None, rate feed-forward FLU) from a MAVLink attitude (NED/FRD q) and
    body rates (FRD), per type_mask bit; rates limited to MAX_RATE_FRD_RAD_S."""
    R = None
    if not ignore_mask & TYPEMASK_ATTITUDE_IGNORE:
        R = R_enu_from_flu_of(matrix_from_quat_wxyz(q_wxyz))
    lim = MAX_RATE_FRD_RAD_S
    r = (
        0.0 if ignore_mask & TYPEMASK_ROLL_RATE_IGNORE else max(-lim[0], min(lim[0], rates_frd[0])),
        0.0 if ignore_mask & TYPEMASK_PITCH_RATE_IGNORE else max(-lim[1], min(lim[1], rates_frd[1])),
        0.0 if ignore_mask & TYPEMASK_YAW_RATE_IGNORE else max(-lim[2], min(lim[2], rates_frd[2])),
    )
    return R, flu_from_frd(r)
