"""What a personality (PX4, ArduPilot) provides to the vehicle core, and the pieces they share.

The core (`sim.vehicle.Vehicle`) owns the airframe, the ground, the clocks, the endpoint, the
parameter table and the telemetry streams, and knows how to fly the own-mode behaviours
(`Behaviour`). A personality owns the rules: its mode numbers and which behaviour each flies,
arming checks, how SET_ATTITUDE_TARGET is interpreted, failsafes, parameter names and defaults,
default telemetry rates and the COMMAND_ACK results it gives. Composition: the vehicle holds one
personality object and calls it; nothing inherits from the plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import ZERO3, Mat3, Vec3

# SET_ATTITUDE_TARGET type_mask bits (common.xml ATTITUDE_TARGET_TYPEMASK); THRUST_BODY_SET is
# newer than the pymavlink dialect installed, so it is named here.
TYPEMASK_ROLL_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE  # 1
TYPEMASK_PITCH_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE  # 2
TYPEMASK_YAW_RATE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE  # 4
TYPEMASK_THRUST_BODY_SET = 32
TYPEMASK_THROTTLE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE  # 64
TYPEMASK_ATTITUDE_IGNORE = mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128
TYPEMASK_RATES_IGNORE = TYPEMASK_ROLL_RATE_IGNORE | TYPEMASK_PITCH_RATE_IGNORE | TYPEMASK_YAW_RATE_IGNORE

# the magic numbers in MAV_CMD_COMPONENT_ARM_DISARM param2
PX4_FORCE_MAGIC = 21196  # PX4: arm or disarm without checks; ArduPilot: disarm in flight
ARDUPILOT_FORCE_ARM_MAGIC = 2989

# tolerance on | |q|^2 - 1 | (ArduPilot's Quaternion::is_unit_length)
QUAT_UNIT_TOLERANCE = 1e-3


class Behaviour(str, Enum):
    """What the core flies. IDLE: motors at zero (disarmed, or armed and sitting on the ground);
    HOLD: position hold at `hold_pos_enu_m`; TAKEOFF: climb to `takeoff_z_enu_m` then the
    personality decides; LAND: descend at `land_speed_m_s` holding x/y, idle once landed;
    EXTERNAL: the client's attitude setpoint (thrust in N, or a climb rate for ArduPilot);
    LEVEL_ALT_HOLD: level at the current heading, climb rate zero (ArduPilot's GUID_TIMEOUT)."""

    IDLE = "idle"
    HOLD = "hold"
    TAKEOFF = "takeoff"
    LAND = "land"
    EXTERNAL = "external"
    LEVEL_ALT_HOLD = "level_alt_hold"


@dataclass
class ExternalSetpoint:
    """A decoded, accepted attitude setpoint in the controller's frames.

    R_enu_from_flu_d: desired attitude, or None for rates only (attitude ignored);
    rate_flu_rad_s_d: body-rate feed-forward (zero on ignored axes);
    thrust_n: collective thrust, or None when `climb_rate_m_s` is the vertical demand (ArduPilot
    without GUID_OPTIONS bit 3). The wire values are kept for ATTITUDE_TARGET. With `position`
    set (a SET_POSITION_TARGET_LOCAL_NED), the other fields are unused.
    """

    R_enu_from_flu_d: Mat3 | None
    rate_flu_rad_s_d: Vec3
    thrust_n: float | None
    climb_rate_m_s: float = 0.0
    thrust_norm: float = 0.0
    type_mask: int = 0
    received_us: int = 0
    position: PositionTarget | None = None  # SET_POSITION_TARGET_LOCAL_NED: flown by the hold controller


@dataclass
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


def position_target_of(m) -> PositionTarget | str:
    """The PositionTarget of a SET_POSITION_TARGET_LOCAL_NED, or the reason it cannot be flown
    ('frame', 'force', 'non_finite', 'nothing'). Only MAV_FRAME_LOCAL_NED is flown."""
    if m.coordinate_frame != mav.MAV_FRAME_LOCAL_NED:
        return "frame"
    mask = int(m.type_mask)
    if mask & mav.POSITION_TARGET_TYPEMASK_FORCE_SET:
        return "force"

    def pick(values_ned, first_bit):
        out = []
        for i in range(3):
            out.append(None if mask & (first_bit << i) else values_ned[i])
        used = [x for x in out if x is not None]
        if not is_finite(*used):
            raise ValueError
        return (out[1], out[0], None if out[2] is None else -out[2])  # NED -> ENU, per axis

    try:
        pos = pick((m.x, m.y, m.z), mav.POSITION_TARGET_TYPEMASK_X_IGNORE)
        vel = pick((m.vx, m.vy, m.vz), mav.POSITION_TARGET_TYPEMASK_VX_IGNORE)
        acc = pick((m.afx, m.afy, m.afz), mav.POSITION_TARGET_TYPEMASK_AX_IGNORE)
    except ValueError:
        return "non_finite"
    yaw = None if mask & mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE else m.yaw
    yaw_rate = None if mask & mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else m.yaw_rate
    if not is_finite(*(x for x in (yaw, yaw_rate) if x is not None)):
        return "non_finite"
    if all(x is None for x in (*pos, *vel, *acc)) and yaw is None and yaw_rate is None:
        return "nothing"
    from offboard.frames import yaw_enu_from_ned

    return PositionTarget(
        pos, vel, acc, None if yaw is None else yaw_enu_from_ned(yaw), None if yaw_rate is None else -yaw_rate, mask
    )


@dataclass
class AttitudeTargetReport:
    """What ATTITUDE_TARGET reports: the attitude, rates (FRD) and thrust the inner loop flies."""

    q_wxyz: tuple = (1.0, 0.0, 0.0, 0.0)
    rate_frd_rad_s: Vec3 = ZERO3
    thrust_norm: float = 0.0
    type_mask: int = 0


@dataclass
class Battery:
    """A 4S LiPo drained by current that rises with thrust; voltage falls linearly with charge."""

    capacity_mah: float = 5000.0
    cells: int = 4
    consumed_mah: float = 0.0
    current_a: float = 0.5

    @property
    def remaining_pct(self) -> float:
        return max(0.0, 100.0 * (1.0 - self.consumed_mah / self.capacity_mah))

    @property
    def voltage_v(self) -> float:
        return self.cells * (3.5 + 0.7 * self.remaining_pct / 100.0)

    def update(self, thrust_norm: float, armed: bool, dt_s: float) -> None:
        self.current_a = 0.5 + (2.0 + 40.0 * thrust_norm * thrust_norm if armed else 0.0)
        self.consumed_mah += self.current_a * dt_s / 3.6


def is_finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def quat_unit_ok(q) -> bool:
    n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]
    return math.isfinite(n2) and abs(n2 - 1.0) < QUAT_UNIT_TOLERANCE


def thrust_body_of(msg) -> tuple[float, float, float]:
    """SET_ATTITUDE_TARGET's extension field thrust_body (float[3] after type_mask, payload bytes
    39..51), read from the raw frame because the installed dialect predates it. MAVLink 2
    truncates trailing zero bytes, so a short payload means zeros."""
    import struct

    buf = bytes(msg.get_msgbuf() or b"")
    if len(buf) < 10 or buf[0] != 0xFD:
        return (0.0, 0.0, 0.0)  # MAVLink 1 has no extensions
    payload = buf[10 : 10 + buf[1]]
    ext = payload[39:51]
    ext = ext + b"\x00" * (12 - len(ext))
    return struct.unpack("<fff", ext)


@dataclass
class CommandContext:
    """One COMMAND_LONG / COMMAND_INT as the personality sees it (params as floats)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int


@dataclass
class ModeChange:
    """The personality's answer to a mode request: a MAV_RESULT and a text when refused."""

    result: int
    text: str = ""
