"""Telemetry into ENU/FLU snapshots (ODOMETRY, LOCAL_POSITION_NED + ATTITUDE_QUATERNION), invalid
samples dropped, freshness by the vehicle's timestamps; autopilot identification, modes and
parameter encodings."""

import math
import struct

import pytest

from offboard.conversions import frames
from offboard.link.autopilot import ARDUPILOT, PX4, HeartbeatInfo, IdentifyError, identify
from offboard.link.mav import mavlink, mavutil
from offboard.link.modes import (
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_POSCTL,
    PX4_TAKEOFF,
    CopterMode,
    copter_mode_name,
    px4_custom_mode,
    px4_mode_name,
)
from offboard.link.telemetry import Source, Telemetry

M = mavlink()
MAV = M.MAVLink(None, srcSystem=1, srcComponent=1)


def test_mode_numbers_agree_with_pymavlinks_mode_tables():
    mu = mavutil()
    px4 = {name: px4_custom_mode(main, sub) for name, (_base, main, sub) in mu.px4_map.items()}
    assert (px4["OFFBOARD"], px4["LOITER"], px4["LAND"], px4["POSCTL"]) == (
        PX4_OFFBOARD,
        PX4_HOLD,
        PX4_LAND,
        PX4_POSCTL,
    )
    assert px4["TAKEOFF"] == PX4_TAKEOFF and px4_mode_name(px4["MISSION"]) == "AUTO.MISSION"
    for mode in CopterMode:
        assert mu.mode_mapping_acm[mode.value] == mode.name == copter_mode_name(mode)
    assert copter_mode_name(13) == "SPORT" and copter_mode_name(99) == "MODE(99)"


def test_every_integer_param_type_is_decoded_bytewise_on_px4():
    wire = struct.unpack("<f", struct.pack("<i", 7))[0]
    names = [e.name for e in M.enums["MAV_PARAM_TYPE"].values() if "INT" in e.name]
    assert len(names) == 8
    for name in names:
        assert PX4.decode_param(wire, getattr(M, name)) == 7.0, name
    for real in (M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_REAL64):
        assert PX4.decode_param(0.25, real) == 0.25


def _wire(msg):
    """A message as the link sees it: packed and parsed again (float32 fields)."""
    return M.MAVLink(None).parse_char(msg.pack(MAV))


def odometry(t_us, pos_ned, q, vel, rates, child=M.MAV_FRAME_BODY_FRD, frame=M.MAV_FRAME_LOCAL_NED):
    return _wire(
        MAV.odometry_encode(
            t_us, frame, child, *pos_ned, list(q), *vel, *rates, [math.nan] * 21, [math.nan] * 21, 0, 0, 100
        )
    )


def test_odometry_body_frame_velocity_is_rotated_into_the_world():
    # facing east (NED yaw 90 deg), moving forward at 2 m/s: that is east, ENU +x
    q = frames.quat_wxyz_from_matrix(frames.matrix_from_euler_zyx(0.0, 0.0, math.pi / 2))
    telem = Telemetry(Source.ODOMETRY)
    assert telem.handle(odometry(5_000_000, (1.0, 2.0, -3.0), q, (2.0, 0.0, 0.5), (0.1, 0.2, 0.3)), rx_s=10.0)
    s = telem.snapshot()
    assert s.pos_enu_m == pytest.approx((2.0, 1.0, 3.0))
    assert s.vel_enu_m_s == pytest.approx((2.0, 0.0, -0.5), abs=1e-6)
    assert s.rate_flu_rad_s == pytest.approx((0.1, -0.2, -0.3), abs=1e-7)
    assert s.yaw_enu_rad == pytest.approx(0.0, abs=1e-6)  # facing east is ENU yaw 0
    assert s.t_vehicle_s == pytest.approx(5.0) and s.position.rx_s == 10.0
    assert s.ages_s(10.25) == pytest.approx((0.25, 0.25))


def test_odometry_world_frame_velocity():
    q = frames.quat_wxyz_from_matrix(frames.matrix_from_euler_zyx(0.0, 0.0, math.pi / 2))
    telem = Telemetry(Source.ODOMETRY)
    telem.handle(odometry(1, (0, 0, 0), q, (2.0, 0.0, 0.5), (0, 0, 0), child=M.MAV_FRAME_LOCAL_NED), 0.0)
    assert telem.snapshot().vel_enu_m_s == pytest.approx((0.0, 2.0, -0.5))  # north is ENU +y


@pytest.mark.parametrize(
    "pos, q, frame",
    [
        ((math.nan, 0, 0), (1, 0, 0, 0), M.MAV_FRAME_LOCAL_NED),  # PX4 sends NaN when invalid
        ((0, 0, 0), (0, 0, 0, 0), M.MAV_FRAME_LOCAL_NED),
        ((0, 0, 0), (1, 0.5, 0, 0), M.MAV_FRAME_LOCAL_NED),
        ((0, 0, 0), (1, 0, 0, 0), M.MAV_FRAME_GLOBAL),
        ((0, 0, 0), (1, 0, 0, 0), M.MAV_FRAME_LOCAL_FRD),  # its heading is not north
    ],
)
def test_invalid_odometry_is_dropped(pos, q, frame):
    telem = Telemetry(Source.ODOMETRY)
    assert not telem.handle(odometry(1, pos, q, (0, 0, 0), (0, 0, 0), frame=frame), 0.0)
    assert telem.snapshot() is None and telem.rejected == 1


def test_position_and_attitude_pair_and_freshness():
    telem = Telemetry(Source.POSITION_AND_ATTITUDE)
    lpn = _wire(MAV.local_position_ned_encode(1000, 1.0, -2.0, -5.0, 0.5, 0.0, -1.0))
    telem.handle(lpn, 1.0)
    assert telem.snapshot() is None  # no attitude yet
    q = frames.quat_wxyz_from_matrix(frames.matrix_from_euler_zyx(0.0, 0.1, 0.0))
    aq = _wire(MAV.attitude_quaternion_encode(1000, *q, 0.0, 0.0, 0.0, [0, 0, 0, 0]))
    telem.handle(aq, 1.001)
    first = telem.snapshot()
    assert first.pos_enu_m == pytest.approx((-2.0, 1.0, 5.0))
    assert first.vel_enu_m_s == pytest.approx((0.0, 0.5, 1.0))
    assert telem.is_newer_than(None) and not telem.is_newer_than(first)
    telem.handle(_wire(MAV.local_position_ned_encode(1010, 1.0, -2.0, -5.0, 0, 0, 0)), 1.01)
    assert not telem.is_newer_than(first)  # attitude still the old one: not a consistent new state
    telem.handle(_wire(MAV.attitude_quaternion_encode(1010, *q, 0, 0, 0, [0, 0, 0, 0])), 1.011)
    assert telem.is_newer_than(first)


def test_messages_of_the_other_source_are_ignored():
    telem = Telemetry(Source.ODOMETRY)
    assert not telem.handle(_wire(MAV.local_position_ned_encode(1, 0, 0, 0, 0, 0, 0)), 0.0)
    assert telem.position is None


def test_status_messages():
    telem = Telemetry()
    telem.handle(_wire(MAV.extended_sys_state_encode(0, M.MAV_LANDED_STATE_ON_GROUND)), 2.0)
    telem.handle(_wire(MAV.statustext_encode(M.MAV_SEVERITY_CRITICAL, b"Arming denied: no offboard signal")), 3.0)
    assert telem.status.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert telem.recent_text(2.5) == ["Arming denied: no offboard signal"]
    assert telem.recent_text(3.5) == []


# ---- autopilots -------------------------------------------------------------------------------


def hb(autopilot, mav_type=M.MAV_TYPE_QUADROTOR, custom=0, base=0):
    return HeartbeatInfo(1, 1, autopilot, mav_type, base, custom, 0, 0.0)


def test_identify():
    assert identify(hb(M.MAV_AUTOPILOT_PX4)) is PX4
    assert identify(hb(M.MAV_AUTOPILOT_ARDUPILOTMEGA)) is ARDUPILOT
    assert identify(hb(M.MAV_AUTOPILOT_GENERIC), "px4") is PX4
    with pytest.raises(IdentifyError, match="--autopilot"):
        identify(hb(M.MAV_AUTOPILOT_GENERIC))
    with pytest.raises(IdentifyError, match="heartbeat says px4"):
        identify(hb(M.MAV_AUTOPILOT_PX4), "ardupilot")
    with pytest.raises(IdentifyError, match="multicopter"):
        identify(hb(M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_FIXED_WING))
    for multicopter in (M.MAV_TYPE_HEXAROTOR, M.MAV_TYPE_OCTOROTOR, M.MAV_TYPE_TRICOPTER, M.MAV_TYPE_COAXIAL):
        assert identify(hb(M.MAV_AUTOPILOT_PX4, multicopter)) is PX4
    assert hb(M.MAV_AUTOPILOT_PX4, base=M.MAV_MODE_FLAG_SAFETY_ARMED).armed


def test_modes():
    assert PX4.is_offboard(PX4_OFFBOARD) and not PX4.is_offboard(PX4_HOLD)
    assert PX4.set_mode_params(PX4_HOLD)[:3] == (1.0, 4.0, 3.0)
    assert PX4.set_mode_params(PX4_OFFBOARD)[:3] == (1.0, 6.0, 0.0)
    assert PX4.applies_setpoints_in(PX4_OFFBOARD) and not PX4.applies_setpoints_in(PX4_POSCTL)
    assert ARDUPILOT.is_offboard(CopterMode.GUIDED_NOGPS) and not ARDUPILOT.is_offboard(CopterMode.GUIDED)
    assert ARDUPILOT.applies_setpoints_in(CopterMode.GUIDED)  # so the runner does not pre-stream there
    assert not ARDUPILOT.applies_setpoints_in(CopterMode.STABILIZE)
    assert ARDUPILOT.set_mode_params(CopterMode.GUIDED_NOGPS)[:2] == (1.0, 20.0)
    assert PX4.mode_name(px4_custom_mode(4, 3)) == "AUTO.LOITER"
    assert ARDUPILOT.mode_name(20) == "GUIDED_NOGPS"
    assert PX4.same_mode(px4_custom_mode(4, 3), PX4_HOLD) and not PX4.same_mode(px4_custom_mode(4, 6), PX4_HOLD)


def test_param_encodings():
    # PX4 puts int32 parameters bytewise into the float; ArduPilot casts them
    wire = struct.unpack("<f", struct.pack("<i", 1))[0]
    assert PX4.decode_param(wire, M.MAV_PARAM_TYPE_INT32) == 1.0
    assert struct.unpack("<i", struct.pack("<f", PX4.encode_param(8, M.MAV_PARAM_TYPE_INT32)))[0] == 8
    assert PX4.decode_param(0.49, M.MAV_PARAM_TYPE_REAL32) == pytest.approx(0.49)
    assert ARDUPILOT.decode_param(8.0, M.MAV_PARAM_TYPE_INT32) == 8.0
    assert ARDUPILOT.encode_param(8, M.MAV_PARAM_TYPE_INT32) == 8.0
    assert PX4.valid_hover_thrust(0.49) and not PX4.valid_hover_thrust(0.0) and not PX4.valid_hover_thrust(math.nan)
