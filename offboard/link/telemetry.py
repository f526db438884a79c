"""Telemetry into one consistent state snapshot in the controller's frames (ENU/FLU).

Sources (chosen per autopilot, see `autopilot`):
- ODOMETRY: position, attitude, velocity and body rates in one message with one timestamp. PX4
  sends frame_id LOCAL_NED and child_frame_id BODY_FRD, velocity then in body FRD (MAVLink's rule:
  the twist is in the child frame); a LOCAL_NED child frame means a world-frame velocity.
- LOCAL_POSITION_NED + ATTITUDE_QUATERNION (ArduPilot): two messages; a snapshot pairs the newest of
  each, and is "fresh" when both are newer than the last one used.

Each part keeps the vehicle's timestamp (s, from time_usec or time_boot_ms) and the monotonic time
it was received, so that the runner can use the vehicle's clock (lockstep) and measure ages.
Non-finite or non-unit values are dropped and counted, never passed on. So is a sample older than
(or as old as) the newest of its message type by the vehicle's own timestamp: a link that reorders
datagrams must not put an old state in front of the controller (`stale`); a jump back of more than
CLOCK_RESTART_S is the vehicle's clock starting again (a reboot) and is taken, counted in
`clock_restarts`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Mat3, Vec3, is_finite, mat_vec
from offboard.control.types import TranslationalState
from offboard.conversions import frames
from offboard.link.truth import TRUTH_TYPES, GroundTruth

QUAT_VALID_TOLERANCE = 1e-2  # float32 quaternions on the wire; anything further off is garbage
# a vehicle timestamp this far behind the newest is a restarted clock, not a late datagram: a
# reordering link delays by a few telemetry periods (tens of ms), a reboot goes back by the uptime
CLOCK_RESTART_S = 1.0

# the messages `Telemetry.handle` reads (the link subscribes it to these)
MESSAGE_TYPES = (
    "ODOMETRY",
    "LOCAL_POSITION_NED",
    "ATTITUDE_QUATERNION",
    "EXTENDED_SYS_STATE",
    "HOME_POSITION",
    "GLOBAL_POSITION_INT",
    "STATUSTEXT",
    *TRUTH_TYPES,  # the simulator's ground truth, when offered (`truth`)
)


class Source(str, Enum):
    """Where the state snapshot comes from (the value is what records and messages show)."""

    ODOMETRY = "odometry"
    POSITION_AND_ATTITUDE = "local_position_ned+attitude_quaternion"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True, slots=True)
class PositionSample:
    t_vehicle_s: float
    rx_s: float  # monotonic receive time
    pos_enu_m: Vec3
    vel_enu_m_s: Vec3


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    t_vehicle_s: float
    rx_s: float
    R_enu_from_flu: Mat3
    rate_flu_rad_s: Vec3


@dataclass(frozen=True, slots=True)
class VehicleState:
    """One snapshot: world ENU position/velocity (m, m/s), attitude body FLU -> ENU, body rate FLU
    (rad/s), with the vehicle's timestamps (s) and monotonic receive times of both parts."""

    position: PositionSample
    attitude: AttitudeSample

    @property
    def t_vehicle_s(self) -> float:
        return self.position.t_vehicle_s

    @property
    def pos_enu_m(self) -> Vec3:
        return self.position.pos_enu_m

    @property
    def vel_enu_m_s(self) -> Vec3:
        return self.position.vel_enu_m_s

    @property
    def R_enu_from_flu(self) -> Mat3:
        return self.attitude.R_enu_from_flu

    @property
    def rate_flu_rad_s(self) -> Vec3:
        return self.attitude.rate_flu_rad_s

    @property
    def yaw_enu_rad(self) -> float:
        return frames.yaw_of_matrix(self.attitude.R_enu_from_flu)

    def translational(self, origin_enu_m: Vec3 = (0.0, 0.0, 0.0)) -> TranslationalState:
        p, o = self.position.pos_enu_m, origin_enu_m
        return TranslationalState((p[0] - o[0], p[1] - o[1], p[2] - o[2]), self.position.vel_enu_m_s)

    def ages_s(self, now_s: float) -> tuple[float, float]:
        """(position age, attitude age) at monotonic time now_s."""
        return now_s - self.position.rx_s, now_s - self.attitude.rx_s


# ---- pure conversions (numbers in, ENU/FLU out) ------------------------------------------------


def attitude_from_q_ned_frd(q_wxyz, rate_frd_rad_s) -> tuple[Mat3, Vec3]:
    """(R_enu_from_flu, rate_flu_rad_s) from a MAVLink [w, x, y, z] quaternion and FRD rates."""
    if not is_finite(q_wxyz) or not is_finite(rate_frd_rad_s):
        raise ValueError("non-finite attitude")
    if frames.quat_norm_error(q_wxyz) > QUAT_VALID_TOLERANCE:
        raise ValueError(f"quaternion {tuple(q_wxyz)} is not unit")
    R_ned_frd = frames.matrix_from_quat_wxyz(q_wxyz)
    return frames.R_enu_from_flu_of(R_ned_frd), frames.flu_from_frd(tuple(rate_frd_rad_s))


def position_from_ned(pos_ned_m, vel_ned_m_s) -> tuple[Vec3, Vec3]:
    if not is_finite(pos_ned_m) or not is_finite(vel_ned_m_s):
        raise ValueError("non-finite position or velocity")
    return frames.enu_from_ned(tuple(pos_ned_m)), frames.enu_from_ned(tuple(vel_ned_m_s))


def odometry_to_enu(frame_id: int, child_frame_id: int, pos_ned_m, q_wxyz, vel_child, rate_frd_rad_s):
    """(pos_enu, vel_enu, R_enu_from_flu, rate_flu) from ODOMETRY fields.

    The velocity is in child_frame_id: BODY_FRD (or BODY_NED, which MAVLink defines as BODY_FRD
    for velocities) -> rotated into NED with the message's own attitude; LOCAL_NED -> used as is.
    Other frames (LOCAL_FRD's heading is not north) are rejected (ValueError)."""
    if frame_id != mav.MAV_FRAME_LOCAL_NED:
        raise ValueError(f"ODOMETRY frame_id {frame_id} is not LOCAL_NED")
    R_enu_flu, rate_flu = attitude_from_q_ned_frd(q_wxyz, rate_frd_rad_s)
    if child_frame_id in (mav.MAV_FRAME_BODY_FRD, mav.MAV_FRAME_BODY_NED):
        vel_ned = mat_vec(frames.matrix_from_quat_wxyz(q_wxyz), tuple(vel_child))
    elif child_frame_id == mav.MAV_FRAME_LOCAL_NED:
        vel_ned = tuple(vel_child)
    else:
        raise ValueError(f"ODOMETRY child_frame_id {child_frame_id} not supported")
    pos_enu, vel_enu = position_from_ned(pos_ned_m, vel_ned)
    return pos_enu, vel_enu, R_enu_flu, rate_flu


# ---- aggregation -------------------------------------------------------------------------------


@dataclass
class LinkStatus:
    """What the vehicle said about itself, beyond the state: landed state, home, text messages."""

    landed_state: int | None = None  # MAV_LANDED_STATE
    landed_rx_s: float | None = None
    home_enu_m: Vec3 | None = None  # HOME_POSITION local x, y, z (ENU)
    global_position_rx_s: float | None = None  # GLOBAL_POSITION_INT seen (ArduPilot before its EKF origin)
    statustext: deque = field(default_factory=lambda: deque(maxlen=20))  # (rx_s, severity, text)


class Telemetry:
    """Feeds on pymavlink messages from the vehicle; keeps the newest valid samples."""

    def __init__(self, source: Source = Source.ODOMETRY):
        self.source = source
        self.position: PositionSample | None = None
        self.attitude: AttitudeSample | None = None
        self.status = LinkStatus()
        self.truth = GroundTruth()  # HOME_POSITION and the truth messages also feed it
        self.rejected = 0  # samples dropped as invalid
        self.rejected_reason = ""
        self.samples = 0
        self.stale = 0  # samples dropped as older than the newest of their type
        self.clock_restarts = 0
        self._newest_t_s: dict[str, float] = {}  # per message type, the vehicle's timestamp

    def _is_stale(self, kind: str, t_vehicle_s: float) -> bool:
        """True (counted) for a sample not newer than the newest of its type; else it becomes it."""
        newest = self._newest_t_s.get(kind)
        if newest is not None and t_vehicle_s <= newest:
            if newest - t_vehicle_s <= CLOCK_RESTART_S:
                self.stale += 1
                return True
            self.clock_restarts += 1
        self._newest_t_s[kind] = t_vehicle_s
        return False

    def set_source(self, source: Source) -> None:
        if source != self.source:
            self.source = source
            self.position = None
            self.attitude = None
            self._newest_t_s.clear()

    def _reject(self, exc: Exception) -> None:
        self.rejected += 1
        self.rejected_reason = str(exc)

    def handle(self, msg, rx_s: float) -> bool:
        """Update from one message; True when it changed the state snapshot."""
        kind = msg.get_type()
        if kind == "ODOMETRY":
            return self.source is Source.ODOMETRY and self._odometry(msg, rx_s)
        if kind == "LOCAL_POSITION_NED":
            return self.source is Source.POSITION_AND_ATTITUDE and self._local_position(msg, rx_s)
        if kind == "ATTITUDE_QUATERNION":
            return self.source is Source.POSITION_AND_ATTITUDE and self._attitude_quaternion(msg, rx_s)
        self._status(kind, msg, rx_s)
        return False

    def _odometry(self, msg, rx_s: float) -> bool:
        try:
            pos, vel, R, rate = odometry_to_enu(
                msg.frame_id,
                msg.child_frame_id,
                (msg.x, msg.y, msg.z),
                msg.q,
                (msg.vx, msg.vy, msg.vz),
                (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
            )
        except ValueError as exc:
            self._reject(exc)
            return False
        t = msg.time_usec * 1e-6
        if self._is_stale("ODOMETRY", t):
            return False
        self.position = PositionSample(t, rx_s, pos, vel)
        self.attitude = AttitudeSample(t, rx_s, R, rate)
        self.samples += 1
        return True

    def _local_position(self, msg, rx_s: float) -> bool:
        try:
            pos, vel = position_from_ned((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        except ValueError as exc:
            self._reject(exc)
            return False
        t = msg.time_boot_ms * 1e-3
        if self._is_stale("LOCAL_POSITION_NED", t):
            return False
        self.position = PositionSample(t, rx_s, pos, vel)
        self.samples += 1
        return True

    def _attitude_quaternion(self, msg, rx_s: float) -> bool:
        try:
            R, rate = attitude_from_q_ned_frd(
                (msg.q1, msg.q2, msg.q3, msg.q4), (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            )
        except ValueError as exc:
            self._reject(exc)
            return False
        t = msg.time_boot_ms * 1e-3
        if self._is_stale("ATTITUDE_QUATERNION", t):
            return False
        self.attitude = AttitudeSample(t, rx_s, R, rate)
        return True

    def _status(self, kind: str, msg, rx_s: float) -> None:
        self.truth.handle(kind, msg, rx_s)
        if kind == "EXTENDED_SYS_STATE":
            self.status.landed_state = msg.landed_state
            self.status.landed_rx_s = rx_s
        elif kind == "HOME_POSITION":
            xyz = (msg.x, msg.y, msg.z)
            if is_finite(xyz):
                self.status.home_enu_m = frames.enu_from_ned(xyz)
        elif kind == "GLOBAL_POSITION_INT":
            self.status.global_position_rx_s = rx_s
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            self.status.statustext.append((rx_s, msg.severity, text.rstrip("\x00")))

    def snapshot(self) -> VehicleState | None:
        if self.position is None or self.attitude is None:
            return None
        return VehicleState(self.position, self.attitude)

    def is_newer_than(self, last: VehicleState | None) -> bool:
        """Both parts newer (by the vehicle's timestamps) than those of `last`."""
        if self.position is None or self.attitude is None:
            return False
        if last is None:
            return True
        return (
            self.position.t_vehicle_s > last.position.t_vehicle_s
            and self.attitude.t_vehicle_s > last.attitude.t_vehicle_s
        )

    def recent_text(self, since_s: float) -> list[str]:
        return [t for (rx, _sev, t) in self.status.statustext if rx >= since_s]
