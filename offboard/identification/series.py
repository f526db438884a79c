"""The time series `offboard.identification.fit` fits, read from a flight's tlog (the runner's `flight.tlog`,
both directions of the offboard link).

Commands: the SET_ATTITUDE_TARGET frames we sent (attitude not masked). Response, from the vehicle
the commands were addressed to: its attitude from whichever of ATTITUDE_QUATERNION, ATTITUDE or
ODOMETRY it sent most often; its NED height and vertical velocity from LOCAL_POSITION_NED, or from
ODOMETRY (velocity rotated from the body frame) when there is no LOCAL_POSITION_NED. Every time is
the frame's arrival time in the tlog (s), one clock for both directions, so the fitted delay is the
one our loop sees. A lockstep flight (a simulated vehicle that advances one period per setpoint) is
read on the vehicle's clock instead (`Clock.VEHICLE`): each response at its own timestamp
(time_boot_ms, or ODOMETRY's time_usec), each command at the timestamp of the newest response
received before it (the vehicle waits at that instant for the setpoint); the tlog's wall clock
says nothing about a lockstep vehicle's time.

The fit uses the flight's airborne part: the longest stretch with commands streaming (gaps below
`MAX_COMMAND_GAP_S`) while the vehicle is at least `MIN_HEIGHT_M` above where it was when the first
command was sent, less `EDGE_S` at each end (take-off and landing transients).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np

from offboard.conversions import frames
from offboard.link.mav import mavlink, mavutil
from offboard.link.telemetry import odometry_to_enu

MAX_COMMAND_GAP_S = 0.2
MIN_HEIGHT_M = 0.5
EDGE_S = 1.0
ATTITUDE_TYPES = ("ATTITUDE_QUATERNION", "ATTITUDE", "ODOMETRY")
KEPT_TYPES = ("SET_ATTITUDE_TARGET", "LOCAL_POSITION_NED", *ATTITUDE_TYPES)


class Clock(str, Enum):
    TLOG = "tlog"  # arrival times (real time: the delay our loop sees)
    VEHICLE = "vehicle"  # the vehicle's timestamps (lockstep)


class LogError(ValueError):
    """A tlog that cannot be identified from; the message says why."""


@dataclass(frozen=True)
class FlightSeries:
    t_cmd_s: np.ndarray
    q_cmd_wxyz: np.ndarray  # (N, 4) LOCAL_NED -> body FRD
    thrust_norm: np.ndarray
    t_att_s: np.ndarray
    q_att_wxyz: np.ndarray  # (M, 4)
    attitude_source: str
    t_pos_s: np.ndarray
    z_ned_m: np.ndarray
    vz_ned_m_s: np.ndarray
    window_s: tuple[float, float]  # the airborne stretch the fit uses
    clock: Clock = Clock.TLOG
    # the responses' (vehicle timestamp, series time) pairs, to map a vehicle time onto the series
    vehicle_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    series_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    command_source: str = "SET_ATTITUDE_TARGET"
    position_source: str = "LOCAL_POSITION_NED"

    def series_time_of(self, t_vehicle_s: float) -> float:
        """A vehicle timestamp (s) on this series' clock."""
        return float(np.interp(t_vehicle_s, self.vehicle_times_s, self.series_times_s))


def _q_of(msg) -> tuple[float, float, float, float]:
    if msg.get_type() == "ATTITUDE":
        return frames.quat_wxyz_from_matrix(frames.matrix_from_euler_zyx(msg.roll, msg.pitch, msg.yaw))
    if msg.get_type() == "ATTITUDE_QUATERNION":
        return (msg.q1, msg.q2, msg.q3, msg.q4)
    q = msg.q
    return (q[0], q[1], q[2], q[3])


def _collect(path: Path) -> tuple[list, dict[str, list]]:
    try:
        log = mavutil().mavlink_connection(str(path))
    except Exception as exc:  # pymavlink raises whatever the file makes it raise
        raise LogError(f"{path}: cannot open as a tlog: {exc}") from None
    commands: list = []
    replies: dict[str, list] = {t: [] for t in KEPT_TYPES[1:]}
    try:
        while (msg := log.recv_match(type=list(KEPT_TYPES))) is not None:
            kind = msg.get_type()
            if kind == "SET_ATTITUDE_TARGET":
                if not msg.type_mask & mavlink().ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
                    commands.append(msg)
            else:
                replies[kind].append(msg)
    finally:
        log.close()
    return commands, replies


def _vehicle_time(msg) -> float:
    return msg.time_usec * 1e-6 if msg.get_type() == "ODOMETRY" else msg.time_boot_ms * 1e-3


def _retimed(commands: list, mine: dict[str, list], clock: Clock) -> tuple[dict[int, float], np.ndarray, np.ndarray]:
    """(time of each message by id(), the responses' vehicle timestamps, their series times)."""
    replies = sorted((m for v in mine.values() for m in v), key=lambda m: m._timestamp)
    arrival = np.array([m._timestamp for m in replies])
    stamp = np.maximum.accumulate(np.array([_vehicle_time(m) for m in replies])) if replies else np.zeros(0)
    if clock is Clock.TLOG:
        return {id(m): m._timestamp for m in [*commands, *replies]}, stamp, arrival
    times = {id(m): float(s) for m, s in zip(replies, stamp)}
    if replies:
        idx = np.clip(np.searchsorted(arrival, [c._timestamp for c in commands], side="right") - 1, 0, None)
        times |= {id(c): float(stamp[i]) for c, i in zip(commands, idx)}
    return times, stamp, stamp


def read_tlog(path: str | Path, clock: Clock = Clock.TLOG) -> FlightSeries:
    """The command and response series of a tlog (LogError when it lacks them), on `clock`."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: {'not a file' if path.exists() else 'no such file'}")
    commands, replies = _collect(path)
    if len(commands) < 100:
        raise LogError(f"{path}: {len(commands)} SET_ATTITUDE_TARGET with an attitude (need >= 100)")
    target = (commands[0].target_system, commands[0].target_component)
    mine = {k: [m for m in v if (m.get_srcSystem(), m.get_srcComponent()) == target] for k, v in replies.items()}
    source = max(ATTITUDE_TYPES, key=lambda k: len(mine[k]))
    att = mine[source]
    times, stamps, series_times = _retimed(commands, mine, clock)
    t_pos, z, vz, pos_source = _vertical(mine, times)
    if len(att) < 100 or t_pos.size < 20:
        raise LogError(
            f"{path}: too little response from system {target[0]}: {len(att)} {source}, {t_pos.size} {pos_source}"
        )
    t_cmd = np.array([times[id(m)] for m in commands])
    series = FlightSeries(
        t_cmd_s=t_cmd,
        q_cmd_wxyz=np.array([tuple(m.q) for m in commands]),
        thrust_norm=np.array([m.thrust for m in commands]),
        t_att_s=np.array([times[id(m)] for m in att]),
        q_att_wxyz=np.array([_q_of(m) for m in att]),
        attitude_source=source,
        t_pos_s=t_pos,
        z_ned_m=z,
        vz_ned_m_s=vz,
        window_s=airborne_window(t_cmd, t_pos, z),
        clock=clock,
        vehicle_times_s=stamps,
        series_times_s=series_times,
    )
    return series


def read_autopilot_series(path: str | Path) -> FlightSeries:
    """The command and response series of the autopilot's own log (a PX4 ULog, an ArduPilot
    DataFlash .bin; `offboard.records.autopilot_log`), on the vehicle's clock: the command is the attitude
    setpoint the autopilot logged (PX4 vehicle_attitude_setpoint, ArduPilot GUIA, else ATT's
    Des*), kept while it was an offboard computer's (PX4: nav_state OFFBOARD; ArduPilot: GUIA's
    stretches), the response its attitude (vehicle_attitude / ATT) and its estimator's height and
    vertical velocity (vehicle_local_position / XKF1). The delay fitted is the autopilot's own, from
    the setpoint's arrival on board: a tlog's adds the link's latency."""
    from offboard.records.autopilot_log import AutopilotLogError, read_autopilot_log

    path = Path(path)
    try:
        log = read_autopilot_log(path)
    except AutopilotLogError as exc:
        raise LogError(str(exc)) from None
    keep = np.ones(log.t_sp_s.size, bool)
    if log.offboard_spans_s is not None:
        keep = np.zeros(log.t_sp_s.size, bool)
        for lo, hi in log.offboard_spans_s:
            keep |= (log.t_sp_s >= lo) & (log.t_sp_s <= hi)
    keep &= np.isfinite(log.thrust_sp_norm) if log.thrust_sp_norm.size == keep.size else False
    if keep.sum() < 100:
        raise LogError(f"{path}: {int(keep.sum())} attitude setpoints of an offboard computer (need >= 100)")
    if log.t_att_s.size < 100 or log.t_pos_s.size < 20:
        raise LogError(
            f"{path}: too little response: {log.t_att_s.size} {log.attitude_source or 'attitude'}, "
            f"{log.t_pos_s.size} {log.position_source or 'local position'}"
        )
    t_cmd = log.t_sp_s[keep]
    z, vz = log.pos_ned_m[:, 2], log.vel_ned_m_s[:, 2]
    return FlightSeries(
        t_cmd_s=t_cmd,
        q_cmd_wxyz=log.q_sp_wxyz[keep],
        thrust_norm=log.thrust_sp_norm[keep],
        t_att_s=log.t_att_s,
        q_att_wxyz=log.q_att_wxyz,
        attitude_source=log.attitude_source,
        t_pos_s=log.t_pos_s,
        z_ned_m=z,
        vz_ned_m_s=vz,
        window_s=airborne_window(t_cmd, log.t_pos_s, z),
        clock=Clock.VEHICLE,
        vehicle_times_s=log.t_att_s,
        series_times_s=log.t_att_s,
        command_source=log.setpoint_source,
        position_source=log.position_source,
    )


def _vertical(mine: dict[str, list], times: dict[int, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """(times, z NED m, vz NED m/s, source): LOCAL_POSITION_NED, or ODOMETRY when the vehicle sent
    no LOCAL_POSITION_NED (its velocity rotated into NED by `telemetry.odometry_to_enu`)."""
    pos = mine["LOCAL_POSITION_NED"]
    if len(pos) >= 20 or not mine["ODOMETRY"]:
        t = np.array([times[id(m)] for m in pos])
        return t, np.array([m.z for m in pos]), np.array([m.vz for m in pos]), "LOCAL_POSITION_NED"
    t_list, z_list, vz_list = [], [], []
    for m in mine["ODOMETRY"]:
        try:
            pos_enu, vel_enu, _, _ = odometry_to_enu(
                m.frame_id, m.child_frame_id, (m.x, m.y, m.z), tuple(m.q), (m.vx, m.vy, m.vz), (0.0, 0.0, 0.0)
            )
        except ValueError:  # a frame we do not read, or a bad quaternion: skip the frame
            continue
        t_list.append(times[id(m)])
        z_list.append(-pos_enu[2])
        vz_list.append(-vel_enu[2])
    return np.array(t_list), np.array(z_list), np.array(vz_list), "ODOMETRY"


def airborne_window(t_cmd_s: np.ndarray, t_pos_s: np.ndarray, z_ned_m: np.ndarray) -> tuple[float, float]:
    """The longest stretch with commands streaming and the vehicle MIN_HEIGHT_M above its height
    at the first command, less EDGE_S at each end (LogError when there is none)."""
    z_ground = float(np.interp(t_cmd_s[0], t_pos_s, z_ned_m))
    height = z_ground - np.interp(t_cmd_s, t_pos_s, z_ned_m)
    ok = height >= MIN_HEIGHT_M
    gap_before = np.diff(t_cmd_s, prepend=t_cmd_s[0]) > MAX_COMMAND_GAP_S
    best, start = (0.0, 0.0), None
    for i in range(t_cmd_s.size + 1):
        run_ends = i == t_cmd_s.size or not ok[i] or gap_before[i]
        if run_ends and start is not None:
            span = (float(t_cmd_s[start]), float(t_cmd_s[i - 1]))
            if span[1] - span[0] > best[1] - best[0]:
                best = span
            start = None
        if i < t_cmd_s.size and ok[i] and start is None:
            start = i
    lo, hi = best[0] + EDGE_S, best[1] - EDGE_S
    if hi - lo < 5.0:
        raise LogError(
            f"no airborne stretch of commands of at least {5.0 + 2 * EDGE_S:.0f} s "
            f"(longest {hi - lo + 2 * EDGE_S:.1f} s)"
        )
    return lo, hi
