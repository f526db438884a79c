"""The autopilot's own log of a flight, read into one shape: PX4's ULog (`.ulg`, read with pyulog)
and ArduPilot's DataFlash (`.bin`, read with pymavlink's DFReader). `offboard analyze` and
`offboard identify` read these beside (or instead of) the tlogs; this module is the one place that
knows the two formats.

Every time is the vehicle's clock in seconds since its boot: ULog's `timestamp` and DataFlash's
`TimeUS` (microseconds) are the clock MAVLink's `time_boot_ms` is taken from on both autopilots, so
a flight.csv's `t_vehicle` and these times line up without any offset.

Frames and units, as logged and as returned (conversions through `offboard.conversions.frames`):

- attitude, returned as q_wxyz (body FRD -> local NED): PX4 vehicle_attitude.q[0..3] (w, x, y, z,
  FRD -> NED already); ArduPilot ATT.Roll/Pitch/Yaw (degrees, ZYX Euler angles about NED).
- attitude setpoint, q_wxyz and thrust 0..1: PX4 vehicle_attitude_setpoint.q_d[0..3] and
  thrust_body[2] (= -thrust: FRD z points down); ArduPilot GUIA Roll/Pitch/Yaw (degrees) and
  Thrust (0..1), the targets GUIDED received, else ATT.DesRoll/DesPitch/DesYaw (degrees, after
  ArduPilot's input shaping) with CTUN.ThO (0..1).
- the estimator's position, pos_ned_m / vel_ned_m_s: PX4 vehicle_local_position x, y, z, vx, vy,
  vz (m, m/s NED about ref_lat/ref_lon/ref_alt); ArduPilot XKF1 PN, PE, PD, VN, VE, VD (core 0,
  m, m/s NED about the EKF origin, ORGN type 0 Lat/Lng/Alt).
- ground truth of a simulator, truth_geodetic (deg, deg, m AMSL): PX4 SIH
  vehicle_local_position_groundtruth (m NED about its own ref_lat/lon/alt, SIH's float origin);
  ArduPilot SITL's SIM Lat/Lng (deg), Alt (m AMSL).
- the estimator's innovations, name -> (t, value): PX4 estimator_innovations gps_hpos[0..1],
  gps_vpos, gps_hvel[0..1], gps_vvel, baro_vpos (m, m/s); ArduPilot XKF3 IPN..IVD (core 0).

PX4 logs the attitude setpoint at ~20 Hz and the attitude at ~250 Hz (the logger's default
profile); ArduPilot's default LOG_BITMASK logs ATT and CTUN at 10 Hz (ATTITUDE_FAST: the loop rate).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from offboard.conversions import frames

ULOG_SUFFIXES = (".ulg",)
DATAFLASH_SUFFIXES = (".bin",)
US = 1e-6


class AutopilotLogError(ValueError):
    """An autopilot log that cannot be read, or lacks what is asked of it: one line for the user."""


def _empty(*shape: int) -> np.ndarray:
    return np.zeros((0, *shape)) if shape else np.zeros(0)


@dataclass
class AutopilotLog:
    """One flight as the autopilot logged it (vehicle clock s; local NED m; quaternions wxyz)."""

    path: Path
    format: str  # "ULog" or "DataFlash"
    t_sp_s: np.ndarray = field(default_factory=_empty)
    q_sp_wxyz: np.ndarray = field(default_factory=lambda: _empty(4))  # setpoint, body FRD -> NED
    thrust_sp_norm: np.ndarray = field(default_factory=_empty)  # 0..1
    setpoint_source: str = ""
    t_att_s: np.ndarray = field(default_factory=_empty)
    q_att_wxyz: np.ndarray = field(default_factory=lambda: _empty(4))
    attitude_source: str = ""
    t_pos_s: np.ndarray = field(default_factory=_empty)
    pos_ned_m: np.ndarray = field(default_factory=lambda: _empty(3))
    vel_ned_m_s: np.ndarray = field(default_factory=lambda: _empty(3))
    position_source: str = ""
    origin_geodetic: tuple[float, float, float] | None = None  # the local frame's origin: deg, deg, m AMSL
    t_truth_s: np.ndarray = field(default_factory=_empty)
    truth_geodetic: np.ndarray = field(default_factory=lambda: _empty(3))
    truth_source: str | None = None
    innovations: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # name -> (t s, value)
    # the stretches (t from, t to; s) the setpoints were an offboard computer's (PX4: nav_state
    # OFFBOARD; ArduPilot: GUIA's span), None when the log does not say
    offboard_spans_s: list[tuple[float, float]] | None = None


def is_autopilot_log(path: str | Path) -> bool:
    """Whether a path names an autopilot log by its suffix (.ulg, .bin in any case)."""
    return Path(path).suffix.lower() in (*ULOG_SUFFIXES, *DATAFLASH_SUFFIXES)


def read_autopilot_log(path: str | Path) -> AutopilotLog:
    """A ULog or a DataFlash log by its suffix (AutopilotLogError when it cannot be read)."""
    path = Path(path)
    if not path.is_file():
        raise AutopilotLogError(f"{path}: {'not a file' if path.exists() else 'no such file'}")
    if path.suffix.lower() in ULOG_SUFFIXES:
        return read_ulog(path)
    if path.suffix.lower() in DATAFLASH_SUFFIXES:
        return read_dataflash(path)
    raise AutopilotLogError(f"{path}: not an autopilot log (want .ulg or .bin)")


# --- PX4 ULog -----------------------------------------------------------------------------------

ULOG_TOPICS = (
    "vehicle_attitude",
    "vehicle_attitude_setpoint",
    "vehicle_local_position",
    "vehicle_local_position_groundtruth",
    "estimator_innovations",
    "vehicle_status",
)
NAV_STATE_OFFBOARD = 14  # vehicle_status.nav_state
ULOG_INNOVATIONS = ("gps_hpos[0]", "gps_hpos[1]", "gps_vpos", "gps_hvel[0]", "gps_hvel[1]", "gps_vvel", "baro_vpos")


def read_ulog(path: str | Path) -> AutopilotLog:
    """PX4's ULog: the topics of ULOG_TOPICS (the first instance of each)."""
    path = Path(path)
    try:
        from pyulog import ULog

        ulog = ULog(str(path), list(ULOG_TOPICS), parse_header_only=False)
    except Exception as exc:  # pyulog raises whatever a damaged file makes it raise
        raise AutopilotLogError(f"{path}: not a readable ULog ({type(exc).__name__}: {exc})") from None
    topics = {}
    for d in ulog.data_list:
        if d.multi_id == 0 and d.name not in topics:
            topics[d.name] = d.data
    if "vehicle_attitude" not in topics and "vehicle_local_position" not in topics:
        raise AutopilotLogError(f"{path}: a ULog without vehicle_attitude or vehicle_local_position")
    log = AutopilotLog(path, "ULog")
    if (att := topics.get("vehicle_attitude")) is not None:
        log.t_att_s = att["timestamp"] * US
        log.q_att_wxyz = np.stack([att[f"q[{i}]"] for i in range(4)], axis=1).astype(float)
        log.attitude_source = "vehicle_attitude"
    if (sp := topics.get("vehicle_attitude_setpoint")) is not None:
        log.t_sp_s = sp["timestamp"] * US
        log.q_sp_wxyz = np.stack([sp[f"q_d[{i}]"] for i in range(4)], axis=1).astype(float)
        log.thrust_sp_norm = -sp["thrust_body[2]"].astype(float)  # FRD z points down: thrust is -z
        log.setpoint_source = "vehicle_attitude_setpoint"
    if (lp := topics.get("vehicle_local_position")) is not None:
        log.t_pos_s = lp["timestamp"] * US
        log.pos_ned_m = np.stack([lp["x"], lp["y"], lp["z"]], axis=1).astype(float)
        log.vel_ned_m_s = np.stack([lp["vx"], lp["vy"], lp["vz"]], axis=1).astype(float)
        log.position_source = "vehicle_local_position"
        ok = (lp["xy_global"] > 0) & (lp["z_global"] > 0)
        if ok.any():  # the estimator's origin; it is set once (a later reset is not followed)
            i = int(np.argmax(ok))
            log.origin_geodetic = (float(lp["ref_lat"][i]), float(lp["ref_lon"][i]), float(lp["ref_alt"][i]))
    if (gt := topics.get("vehicle_local_position_groundtruth")) is not None:
        ok = (gt["xy_global"] > 0) & (gt["z_global"] > 0)
        if ok.any():
            ned = np.stack([gt["x"][ok], gt["y"][ok], gt["z"][ok]], axis=1).astype(float)
            refs = np.stack([gt["ref_lat"][ok], gt["ref_lon"][ok], gt["ref_alt"][ok]], axis=1).astype(float)
            log.t_truth_s = gt["timestamp"][ok] * US
            log.truth_geodetic = np.array(
                [frames.geodetic_from_ned(tuple(p), *r) for p, r in zip(ned, refs)], dtype=float
            ).reshape(-1, 3)
            log.truth_source = "vehicle_local_position_groundtruth"
    if (st := topics.get("vehicle_status")) is not None:
        log.offboard_spans_s = _spans(st["timestamp"] * US, st["nav_state"] == NAV_STATE_OFFBOARD)
    if (inn := topics.get("estimator_innovations")) is not None:
        t = inn["timestamp"] * US
        log.innovations = {name: (t, inn[name].astype(float)) for name in ULOG_INNOVATIONS if name in inn}
    return log


def _spans(t_s: np.ndarray, on: np.ndarray, starts: np.ndarray | None = None) -> list[tuple[float, float]]:
    """The (first, last) times of each run of `on` samples; `starts` marks samples that begin a
    new run (a pause in a stream)."""
    spans: list[tuple[float, float]] = []
    start = None
    for i, flag in enumerate(on):
        if start is not None and starts is not None and starts[i]:
            spans.append((float(t_s[start]), float(t_s[i - 1])))
            start = None
        if flag and start is None:
            start = i
        if start is not None and (not flag or i == on.size - 1):
            spans.append((float(t_s[start]), float(t_s[i])))
            start = None
    return spans


# --- ArduPilot DataFlash ------------------------------------------------------------------------

DATAFLASH_TYPES = ("ATT", "CTUN", "GUIA", "XKF1", "XKF3", "ORGN", "SIM")
MIN_GUIA = 100  # GUIA frames for them to be read as the setpoint
GUIA_GAP_S = 0.5  # a longer pause between GUIA frames ends an offboard stretch
DATAFLASH_INNOVATIONS = ("IPN", "IPE", "IPD", "IVN", "IVE", "IVD")


def _dataflash_rows(path: Path) -> dict[str, list]:
    try:
        from pymavlink import DFReader

        reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
    except Exception as exc:
        raise AutopilotLogError(f"{path}: not a readable DataFlash log ({type(exc).__name__}: {exc})") from None
    rows: dict[str, list] = {t: [] for t in DATAFLASH_TYPES}
    try:
        while (msg := reader.recv_match(type=list(DATAFLASH_TYPES))) is not None:
            kind = msg.get_type()
            if kind in ("XKF1", "XKF3") and getattr(msg, "C", 0) != 0:
                continue  # EKF cores other than the first
            rows[kind].append(msg)
    except Exception as exc:
        raise AutopilotLogError(f"{path}: a damaged DataFlash log ({type(exc).__name__}: {exc})") from None
    finally:
        reader.close()
    return rows


def _quat_of_euler_deg(roll_deg: float, pitch_deg: float, yaw_deg: float) -> tuple[float, float, float, float]:
    R = frames.matrix_from_euler_zyx(np.radians(roll_deg), np.radians(pitch_deg), np.radians(yaw_deg))
    return frames.quat_wxyz_from_matrix(R)


def read_dataflash(path: str | Path) -> AutopilotLog:
    """ArduPilot's DataFlash log: ATT, CTUN, XKF1 / XKF3 (core 0), ORGN and SIM."""
    path = Path(path)
    rows = _dataflash_rows(path)
    if not rows["ATT"] and not rows["XKF1"]:
        raise AutopilotLogError(f"{path}: a DataFlash log without ATT or XKF1 messages")
    log = AutopilotLog(path, "DataFlash")
    att = rows["ATT"]
    if att:
        log.t_att_s = np.array([m.TimeUS * US for m in att])
        log.q_att_wxyz = np.array([_quat_of_euler_deg(m.Roll, m.Pitch, m.Yaw) for m in att]).reshape(-1, 4)
        log.attitude_source = "ATT"
        log.t_sp_s = log.t_att_s.copy()
        log.q_sp_wxyz = np.array([_quat_of_euler_deg(m.DesRoll, m.DesPitch, m.DesYaw) for m in att]).reshape(-1, 4)
        ctun = rows["CTUN"]
        if ctun:  # the thrust the attitude controller output, at the ATT times
            t_c = np.array([m.TimeUS * US for m in ctun])
            log.thrust_sp_norm = np.interp(log.t_sp_s, t_c, [m.ThO for m in ctun])
        else:
            log.thrust_sp_norm = np.full(log.t_sp_s.size, np.nan)
        log.setpoint_source = "ATT.Des*"
    guia = rows["GUIA"]
    if len(guia) >= MIN_GUIA:  # the attitude targets GUIDED received (ours), before its input shaping
        log.t_sp_s = np.array([m.TimeUS * US for m in guia])
        log.q_sp_wxyz = np.array([_quat_of_euler_deg(m.Roll, m.Pitch, m.Yaw) for m in guia]).reshape(-1, 4)
        log.thrust_sp_norm = np.array([m.Thrust for m in guia], dtype=float)
        log.setpoint_source = "GUIA"
        gap = np.diff(log.t_sp_s, prepend=-np.inf) > GUIA_GAP_S
        log.offboard_spans_s = _spans(log.t_sp_s, np.ones(log.t_sp_s.size, bool), starts=gap)
    kf = rows["XKF1"]
    if kf:
        log.t_pos_s = np.array([m.TimeUS * US for m in kf])
        log.pos_ned_m = np.array([(m.PN, m.PE, m.PD) for m in kf], dtype=float).reshape(-1, 3)
        log.vel_ned_m_s = np.array([(m.VN, m.VE, m.VD) for m in kf], dtype=float).reshape(-1, 3)
        log.position_source = "XKF1"
    origins = [m for m in rows["ORGN"] if m.Type == 0]  # 0: the EKF origin, 1: home
    if origins:
        o = origins[0]
        log.origin_geodetic = (float(o.Lat), float(o.Lng), float(o.Alt))
    sim = rows["SIM"]
    if sim:
        log.t_truth_s = np.array([m.TimeUS * US for m in sim])
        log.truth_geodetic = np.array([(m.Lat, m.Lng, m.Alt) for m in sim], dtype=float).reshape(-1, 3)
        log.truth_source = "SIM"
    kf3 = rows["XKF3"]
    if kf3:
        t = np.array([m.TimeUS * US for m in kf3])
        log.innovations = {
            name: (t, np.array([getattr(m, name) for m in kf3], dtype=float)) for name in DATAFLASH_INNOVATIONS
        }
    return log
