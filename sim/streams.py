"""The vehicle's outgoing MAVLink streams: which messages are due (rates in simulated time) and
how each is built from the vehicle's state, in MAVLink's frames (LOCAL_NED, body FRD) through
`offboard.conversions.frames`. (The opposite direction, a client's telemetry in, is offboard/link/telemetry.py.)

`Streams` keeps one interval per message id, in microseconds of simulated time (-1: off), and
says which messages are due after a step. Intervals follow MAV_CMD_SET_MESSAGE_INTERVAL's meaning:
0 restores the personality's default, -1 stops the stream.

`Snapshot` is the state of one instant converted once (NED position and velocity, FRD rates, the
NED-from-FRD rotation, its quaternion and Euler angles, geodetic position from the fixed home), so
that the several messages sent after one step agree with each other and cost one conversion.

Geodetic position: `Home.geodetic_of` (flat-earth tangent plane at the origin). The builders read
the vehicle through `StreamSource`, what a message needs of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Vec3, mat_T_vec
from offboard.conversions.frames import (
    R_ned_from_frd_of,
    euler_zyx_from_matrix,
    frd_from_flu,
    ned_from_enu,
    quat_wxyz_from_matrix,
)
from sim.battery import Battery
from sim.boot import EstimatorReport
from sim.dynamics import PlantState
from sim.home import Home

NAN = float("nan")
STANDARD_GRAVITY_M_S2 = 9.80665
# the simulators' ground truth: sent only by the personality that offers it (`can_build`)
TRUTH_MESSAGES = frozenset({mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mav.MAVLINK_MSG_ID_SIM_STATE})


@dataclass
class AttitudeTargetReport:
    """What ATTITUDE_TARGET reports: the attitude (NED/FRD), rates (FRD) and thrust the inner loop flies."""

    q_wxyz: tuple = (1.0, 0.0, 0.0, 0.0)
    rate_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)
    thrust_norm: float = 0.0
    type_mask: int = 0


class StreamSource(Protocol):
    """What the message builders read of the vehicle."""

    @property
    def time_usec(self) -> int: ...
    @property
    def time_boot_ms(self) -> int: ...
    @property
    def gps_fix(self) -> bool: ...
    @property
    def home(self) -> Home: ...
    @property
    def battery(self) -> Battery: ...
    @property
    def landed_state(self) -> int: ...
    @property
    def attitude_target(self) -> AttitudeTargetReport: ...
    @property
    def estimator(self) -> EstimatorReport: ...
    def heartbeat_message(self): ...


class Snapshot:
    """The airframe state at one instant in MAVLink frames (see module docstring)."""

    __slots__ = (
        "pos_ned_m",
        "vel_ned_m_s",
        "R_ned_from_frd",
        "q_wxyz",
        "roll_rad",
        "pitch_rad",
        "yaw_rad",
        "rate_frd_rad_s",
        "vel_frd_m_s",
        "lat_deg",
        "lon_deg",
        "alt_m",
    )

    def __init__(self, s: PlantState, home: Home):
        self.pos_ned_m = ned_from_enu(s.pos_enu_m)
        self.vel_ned_m_s = ned_from_enu(s.vel_enu_m_s)
        R = R_ned_from_frd_of(s.R_enu_from_flu)
        self.R_ned_from_frd = R
        self.q_wxyz = quat_wxyz_from_matrix(R)
        self.roll_rad, self.pitch_rad, self.yaw_rad = euler_zyx_from_matrix(R)
        self.rate_frd_rad_s = frd_from_flu(s.rate_flu_rad_s)
        self.vel_frd_m_s = mat_T_vec(R, self.vel_ned_m_s)
        self.lat_deg, self.lon_deg, self.alt_m = home.geodetic_of(self.pos_ned_m)


class Streams:
    """Per-message intervals in simulated microseconds and the time each is next due."""

    def __init__(self, defaults_hz: dict[int, float]):
        self._default_us = {mid: us_of_hz(hz) for mid, hz in defaults_hz.items()}
        self._interval_us: dict[int, int] = dict(self._default_us)
        self._next_us: dict[int, int] = {mid: 0 for mid in self._interval_us}

    def interval_us(self, msg_id: int) -> int:
        """-1 when the message is not streamed."""
        return self._interval_us.get(msg_id, -1)

    def set_interval_us(self, msg_id: int, interval_us: int, now_us: int) -> None:
        if interval_us == 0:
            interval_us = self._default_us.get(msg_id, -1)
        if interval_us < 0:
            self._interval_us.pop(msg_id, None)
            self._next_us.pop(msg_id, None)
            return
        self._interval_us[msg_id] = max(1, int(interval_us))
        self._next_us[msg_id] = now_us  # first one at the next step

    def set_rate_hz(self, msg_id: int, rate_hz: float, now_us: int) -> None:
        self.set_interval_us(msg_id, us_of_hz(rate_hz), now_us)

    def due(self, now_us: int) -> list[int]:
        """Message ids due at now_us, each at most once; the schedule moves on by whole intervals
        (no burst after a pause: a stream that fell behind restarts from now)."""
        out = []
        for mid, nxt in self._next_us.items():
            if now_us >= nxt:
                out.append(mid)
                interval = self._interval_us[mid]
                nxt += interval
                if nxt <= now_us:
                    nxt = now_us + interval
                self._next_us[mid] = nxt
        return out

    def active(self) -> dict[int, int]:
        return dict(self._interval_us)


def us_of_hz(hz: float) -> int:
    """A rate as an interval in microseconds; -1 (off) for a rate that is not positive."""
    return -1 if not hz > 0 else max(1, int(round(1e6 / hz)))


# ---- builders ---------------------------------------------------------------------------------
# Each takes the vehicle (for its clocks and status) and the step's Snapshot and returns the
# message's class and its constructor's arguments (or a message, or None): `build` makes it.


def sensors_present(gps_fix: bool) -> int:
    """SYS_STATUS sensors. Without a GPS fix the local position is taken to come from an
    external source (motion capture, vision), reported as VISION_POSITION."""
    if gps_fix:
        return SENSORS_PRESENT
    return SENSORS_PRESENT | mav.MAV_SYS_STATUS_SENSOR_VISION_POSITION


def sensors_health(gps_fix: bool, prearm_ok: bool = True) -> int:
    """SYS_STATUS health: every present sensor healthy, but the GPS without a fix, and the
    pre-arm bit while the pre-arm checks fail (a boot)."""
    if not prearm_ok:
        return sensors_health(gps_fix) & ~mav.MAV_SYS_STATUS_PREARM_CHECK
    if gps_fix:
        return SENSORS_PRESENT
    return sensors_present(gps_fix) & ~mav.MAV_SYS_STATUS_SENSOR_GPS


SENSORS_PRESENT = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)


def build(msg_id: int, v: StreamSource, s: Snapshot):
    """The message `msg_id` for vehicle v now, or None when this vehicle cannot produce it."""
    built = build_args(msg_id, v, s)
    if isinstance(built, tuple):
        cls, args = built
        return cls(*args)
    return built


def build_args(msg_id: int, v: StreamSource, s: Snapshot):
    """What `build` makes the message of: (its pymavlink class, its constructor's arguments), or
    a message, or None (offboard.link.wire.send_args sends the first without making the message)."""
    fn = _BUILDERS.get(msg_id)
    return fn(v, s) if fn is not None else None


def can_build(msg_id: int, offered: frozenset[int] = frozenset()) -> bool:
    """Whether this vehicle can send msg_id; a simulator's ground-truth message (TRUTH_MESSAGES) only
    when the personality offers it (`offered`: PX4 HIL_STATE_QUATERNION, ArduPilot SIM_STATE)."""
    return msg_id in _BUILDERS and (msg_id not in TRUTH_MESSAGES or msg_id in offered)


def _heartbeat(v: StreamSource, s: Snapshot):
    return v.heartbeat_message()


def _attitude(v: StreamSource, s: Snapshot):
    r = s.rate_frd_rad_s
    return mav.MAVLink_attitude_message, (v.time_boot_ms, s.roll_rad, s.pitch_rad, s.yaw_rad, r[0], r[1], r[2])


def _attitude_quaternion(v: StreamSource, s: Snapshot):
    q, r = s.q_wxyz, s.rate_frd_rad_s
    return mav.MAVLink_attitude_quaternion_message, (
        v.time_boot_ms,
        q[0],
        q[1],
        q[2],
        q[3],
        r[0],
        r[1],
        r[2],
        (0.0, 0.0, 0.0, 0.0),
    )


def _local_position_ned(v: StreamSource, s: Snapshot):
    p, vel = s.pos_ned_m, s.vel_ned_m_s
    return mav.MAVLink_local_position_ned_message, (v.time_boot_ms, p[0], p[1], p[2], vel[0], vel[1], vel[2])


_NAN21 = (NAN,) + (0.0,) * 20


def _odometry(v: StreamSource, s: Snapshot):
    """PX4's ODOMETRY: pose in LOCAL_NED, velocity and rates in body FRD (child_frame_id)."""
    p, q, vb, r = s.pos_ned_m, s.q_wxyz, s.vel_frd_m_s, s.rate_frd_rad_s
    return mav.MAVLink_odometry_message, (
        v.time_usec,
        mav.MAV_FRAME_LOCAL_NED,
        mav.MAV_FRAME_BODY_FRD,
        p[0],
        p[1],
        p[2],
        q,
        vb[0],
        vb[1],
        vb[2],
        r[0],
        r[1],
        r[2],
        _NAN21,
        _NAN21,
        v.estimator.reset_counter,  # counts the estimate's jumps (a boot's resets; else 0)
        mav.MAV_ESTIMATOR_TYPE_AUTOPILOT,
        100,
    )


def _global_position_int(v: StreamSource, s: Snapshot):
    if not v.gps_fix:
        return None  # no global position without a fix (local position still streams)
    vel = s.vel_ned_m_s
    hdg = int(round(math.degrees(s.yaw_rad) * 100.0)) % 36000
    rel_alt_m = s.alt_m - v.home.alt_m
    return mav.MAVLink_global_position_int_message, (
        v.time_boot_ms,
        int(round(s.lat_deg * 1e7)),
        int(round(s.lon_deg * 1e7)),
        int(round(s.alt_m * 1000.0)),
        int(round(rel_alt_m * 1000.0)),
        _cm(vel[0]),
        _cm(vel[1]),
        _cm(vel[2]),
        hdg,
    )


def _gps_raw_int(v: StreamSource, s: Snapshot):
    if not v.gps_fix:
        return mav.MAVLink_gps_raw_int_message, (
            v.time_usec,
            mav.GPS_FIX_TYPE_NO_FIX,
            0,
            0,
            0,
            65535,
            65535,
            0,
            65535,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    vel = s.vel_ned_m_s
    ground_speed = math.hypot(vel[0], vel[1])
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) * 100.0)) % 36000 if ground_speed > 0.2 else 65535
    return mav.MAVLink_gps_raw_int_message, (
        v.time_usec,
        mav.GPS_FIX_TYPE_3D_FIX,
        int(round(s.lat_deg * 1e7)),
        int(round(s.lon_deg * 1e7)),
        int(round(s.alt_m * 1000.0)),
        70,
        100,
        int(round(ground_speed * 100.0)),
        cog,
        12,
        int(round(s.alt_m * 1000.0)),
        500,
        700,
        200,
        0,
        0,
    )


def _sys_status(v: StreamSource, s: Snapshot):
    b = v.battery
    return mav.MAVLink_sys_status_message, (
        sensors_present(v.gps_fix),
        sensors_present(v.gps_fix),
        sensors_health(v.gps_fix, v.estimator.prearm_failure is None),
        250,
        int(b.voltage_v * 1000.0),
        int(b.current_a * 100.0),
        int(b.remaining_pct),
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def _estimator_status(v: StreamSource, s: Snapshot):
    """PX4's ESTIMATOR_STATUS: the flags (a boot's, else all good); ratios and accuracies nominal."""
    return mav.MAVLink_estimator_status_message, (
        v.time_usec,
        v.estimator.px4_flags,
        0.1,
        0.1,
        0.1,
        0.1,
        0.0,
        NAN,
        0.5,
        0.5,
    )


def _ekf_status_report(v: StreamSource, s: Snapshot):
    """ArduPilot's EKF_STATUS_REPORT: the flags (a boot's, else all good), variances nominal."""
    return mav.MAVLink_ekf_status_report_message, (v.estimator.ekf_flags, 0.1, 0.1, 0.1, 0.1, 0.1)


def _extended_sys_state(v: StreamSource, s: Snapshot):
    return mav.MAVLink_extended_sys_state_message, (mav.MAV_VTOL_STATE_UNDEFINED, v.landed_state)


def _home_position(v: StreamSource, s: Snapshot):
    h = v.home
    return mav.MAVLink_home_position_message, (
        int(round(h.lat_deg * 1e7)),
        int(round(h.lon_deg * 1e7)),
        int(round(h.alt_m * 1000.0)),
        h.pos_ned_m[0],
        h.pos_ned_m[1],
        h.pos_ned_m[2],
        (1.0, 0.0, 0.0, 0.0),
        0.0,
        0.0,
        0.0,
        v.time_usec,
    )


def _attitude_target(v: StreamSource, s: Snapshot):
    t = v.attitude_target
    return mav.MAVLink_attitude_target_message, (
        v.time_boot_ms,
        t.type_mask,
        t.q_wxyz,
        t.rate_frd_rad_s[0],
        t.rate_frd_rad_s[1],
        t.rate_frd_rad_s[2],
        t.thrust_norm,
    )


def _battery_status(v: StreamSource, s: Snapshot):
    b = v.battery
    cells = [min(65534, int(b.voltage_v * 1000.0))] + [65535] * 9
    return mav.MAVLink_battery_status_message, (
        0,
        mav.MAV_BATTERY_FUNCTION_ALL,
        mav.MAV_BATTERY_TYPE_LIPO,
        32767,
        cells,
        int(b.current_a * 100.0),
        int(b.consumed_mah),
        -1,
        int(b.remaining_pct),
        0,
        mav.MAV_BATTERY_CHARGE_STATE_OK,
        (0, 0, 0, 0),
        0,
        0,
    )


def _timesync(v: StreamSource, s: Snapshot):
    """The autopilot's own time-sync request (tc1 = 0, ts1 = its time in ns)."""
    return mav.MAVLink_timesync_message, (0, v.time_usec * 1000)


def _vfr_hud(v: StreamSource, s: Snapshot):
    vel = s.vel_ned_m_s
    hdg = int(round(math.degrees(s.yaw_rad))) % 360
    return mav.MAVLink_vfr_hud_message, (
        0.0,
        math.hypot(vel[0], vel[1]),
        hdg,
        int(round(100.0 * v.attitude_target.thrust_norm)),
        s.alt_m,
        -vel[2],
    )


def _hil_state_quaternion(v: StreamSource, s: Snapshot):
    """PX4 SITL's ground truth, from the plant's true state. time_usec is 0 as PX4 SIH sends it
    (the recordings: the truth is aligned by its arrival); accelerations are not modelled (0)."""
    vel = s.vel_ned_m_s
    rate = s.rate_frd_rad_s
    return mav.MAVLink_hil_state_quaternion_message, (
        0,
        s.q_wxyz,
        rate[0],
        rate[1],
        rate[2],
        int(round(s.lat_deg * 1e7)),
        int(round(s.lon_deg * 1e7)),
        int(round(s.alt_m * 1000.0)),
        _cm(vel[0]),
        _cm(vel[1]),
        _cm(vel[2]),
        0,
        min(65535, int(round(100.0 * math.hypot(*vel)))),
        0,
        0,
        0,
    )


def _sim_state(v: StreamSource, s: Snapshot):
    """ArduPilot SITL's ground truth (lat / lon also as 1e-7 deg floats, as ArduPilot fills them; alt
    m AMSL), from the plant's true state; accelerations are not modelled (0, and -g in z as at rest)."""
    q, rate, vel = s.q_wxyz, s.rate_frd_rad_s, s.vel_ned_m_s
    lat_e7, lon_e7 = int(round(s.lat_deg * 1e7)), int(round(s.lon_deg * 1e7))
    return mav.MAVLink_sim_state_message, (
        q[0],
        q[1],
        q[2],
        q[3],
        s.roll_rad,
        s.pitch_rad,
        s.yaw_rad,
        0.0,
        0.0,
        -STANDARD_GRAVITY_M_S2,
        rate[0],
        rate[1],
        rate[2],
        float(lat_e7),
        float(lon_e7),
        s.alt_m,
        0.0,
        0.0,
        vel[0],
        vel[1],
        vel[2],
        lat_e7,
        lon_e7,
    )


def _cm(x_m_s: float) -> int:
    return max(-32768, min(32767, int(round(x_m_s * 100.0))))


_BUILDERS = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    mav.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
    mav.MAVLINK_MSG_ID_ODOMETRY: _odometry,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
    mav.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: _estimator_status,
    mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _ekf_status_report,
    mav.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    mav.MAVLINK_MSG_ID_ATTITUDE_TARGET: _attitude_target,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    mav.MAVLINK_MSG_ID_TIMESYNC: _timesync,
    mav.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: _hil_state_quaternion,
    mav.MAVLINK_MSG_ID_SIM_STATE: _sim_state,
}
