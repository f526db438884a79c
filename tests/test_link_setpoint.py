"""SET_ATTITUDE_TARGET encoding: exact fields, type_mask, the NED/FRD quaternion and its yaw, thrust
scaling and limits, and that nothing non-finite can be encoded."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.control.thrust_attitude import ThrustLimits, attitude_thrust_from_force
from offboard.control.types import AttitudeThrustCommand
from offboard.conversions import frames
from offboard.conversions.thrust_model import ThrustModel
from offboard.link import setpoint as spm
from offboard.link.mav import mavlink
from offboard.link.mavlink_extras import ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET
from offboard.link.setpoint import (
    AttitudeSetpoint,
    InvalidSetpointError,
    encode,
    hold_setpoint,
    q_wxyz_ned_frd_of,
    setpoint_from_command,
    thrust_range,
    validate,
)

M = mavlink()
S = math.sqrt(0.5)
MODEL = ThrustModel(2.0, 9.8, 0.5)  # 39.2 N per unit


def test_type_mask_ignores_exactly_the_three_rates_and_never_the_attitude_or_the_thrust():
    sp = hold_setpoint(frames.matrix_from_euler_zyx(0.0, 0.0, 0.3), 0.4)
    rates = (
        M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
        M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
        M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
    )
    assert sp.type_mask == spm.RATES_IGNORE == sum(rates)
    assert not sp.type_mask & (M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
    # bit 32 (THRUST_BODY_SET) is newer than this pymavlink's common.xml: defined in mavlink_extras, never set
    assert getattr(M, "ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET", 32) == ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET
    assert not sp.type_mask & ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET


# ---- yaw: the 90-degree pitfalls --------------------------------------------------------------


@pytest.mark.parametrize(
    "yaw_enu_deg, q_expected",
    [
        (90.0, (1.0, 0.0, 0.0, 0.0)),  # facing north: NED heading 0 -> identity
        (0.0, (S, 0.0, 0.0, S)),  # facing east: NED heading +90 (clockwise from north)
        (180.0, (S, 0.0, 0.0, -S)),  # facing west: NED heading -90
        (-90.0, (0.0, 0.0, 0.0, 1.0)),  # facing south: NED heading 180 (w >= 0 picks this sign)
    ],
)
def test_level_heading_quaternions(yaw_enu_deg, q_expected):
    R = frames.matrix_from_euler_zyx(0.0, 0.0, math.radians(yaw_enu_deg))
    q = q_wxyz_ned_frd_of(R)
    assert q == pytest.approx(q_expected, abs=1e-12)
    _, _, yaw_ned = frames.euler_zyx_from_matrix(frames.matrix_from_quat_wxyz(q))
    assert frames.wrap_pi(yaw_ned - math.radians(90.0 - yaw_enu_deg)) == pytest.approx(0.0, abs=1e-12)


def _ned_euler(cmd):
    return frames.euler_zyx_from_matrix(frames.matrix_from_quat_wxyz(q_wxyz_ned_frd_of(cmd.R_enu_from_flu_d)))


def test_accelerating_forward_pitches_nose_down_in_frd():
    # facing north (ENU yaw 90 deg), accelerate north (ENU +y): nose down = negative FRD pitch
    cmd, _ = attitude_thrust_from_force((0.0, 5.0, 19.6), math.radians(90.0), 0.0, 0.0, ThrustLimits())
    roll, pitch, yaw = _ned_euler(cmd)
    assert pitch == pytest.approx(-math.atan2(5.0, 19.6), abs=1e-9)
    assert roll == pytest.approx(0.0, abs=1e-9) and yaw == pytest.approx(0.0, abs=1e-9)


def test_accelerating_right_rolls_right_in_frd():
    # facing north, accelerate east (ENU +x, the vehicle's right): right wing down = positive roll
    cmd, _ = attitude_thrust_from_force((5.0, 0.0, 19.6), math.radians(90.0), 0.0, 0.0, ThrustLimits())
    roll, pitch, yaw = _ned_euler(cmd)
    assert roll == pytest.approx(math.atan2(5.0, 19.6), abs=1e-9)
    assert pitch == pytest.approx(0.0, abs=1e-9) and yaw == pytest.approx(0.0, abs=1e-9)


def test_facing_east_accelerating_east_is_nose_down():
    cmd, _ = attitude_thrust_from_force((5.0, 0.0, 19.6), 0.0, 0.0, 0.0, ThrustLimits())
    roll, pitch, yaw = _ned_euler(cmd)
    assert pitch < -0.2 and abs(roll) < 1e-9
    assert yaw == pytest.approx(math.pi / 2, abs=1e-9)


def test_quaternion_against_pymavlinks_own_dcm():
    from pymavlink.quaternion import Quaternion

    R = frames.matrix_from_euler_zyx(0.3, -0.2, 1.1)  # ENU/FLU
    q = q_wxyz_ned_frd_of(R)
    dcm = Quaternion(list(q)).dcm  # pymavlink: body -> earth rotation of a [w, x, y, z] quaternion
    rows = [(r.x, r.y, r.z) for r in (dcm.a, dcm.b, dcm.c)]
    R_ned = frames.R_ned_from_frd_of(R)
    for i in range(3):
        for j in range(3):
            assert rows[i][j] == pytest.approx(R_ned[3 * i + j], abs=1e-12)


angles = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_round_trip_enu_flu_to_mavlink_and_back(roll, pitch, yaw):
    from offboard.link.telemetry import attitude_from_q_ned_frd

    R = frames.matrix_from_euler_zyx(roll, pitch, yaw)
    q = q_wxyz_ned_frd_of(R)
    assert q[0] >= 0.0 and frames.quat_norm_error(q) < 1e-12
    R_back, rate_back = attitude_from_q_ned_frd(q, (0.1, -0.2, 0.3))
    assert R_back == pytest.approx(R, abs=1e-12)
    assert rate_back == pytest.approx((0.1, 0.2, -0.3))


# ---- the setpoint -------------------------------------------------------------------------------


def test_setpoint_fields_exactly():
    R = frames.matrix_from_euler_zyx(0.1, -0.05, 0.4)
    cmd = AttitudeThrustCommand(19.6, R, (0.01, 0.02, 0.3), (0.0, 0.0, 0.0))
    sp = setpoint_from_command(cmd, MODEL)
    assert sp.q_wxyz_ned_frd == q_wxyz_ned_frd_of(R)
    assert sp.rate_frd_rad_s == pytest.approx((0.01, -0.02, -0.3))  # FLU -> FRD: y and z flip
    assert sp.thrust_norm == pytest.approx(0.5)  # 19.6 N = hover of the nominal 2 kg at 0.5
    assert sp.type_mask == 0
    no_rates = setpoint_from_command(cmd, MODEL, with_rates=False)
    assert no_rates.rate_frd_rad_s is None and no_rates.type_mask == 7


def test_thrust_scaling_and_clamping():
    R = frames.matrix_from_euler_zyx(0.0, 0.0, 0.0)
    assert setpoint_from_command(AttitudeThrustCommand(9.8, R), MODEL).thrust_norm == pytest.approx(0.25)
    rng = thrust_range(MODEL, 0.5, 35.28)
    assert (rng.lo, rng.hi) == pytest.approx((0.5 / 39.2, 0.9))
    assert setpoint_from_command(AttitudeThrustCommand(60.0, R), MODEL, rng).thrust_norm == pytest.approx(0.9)
    assert setpoint_from_command(AttitudeThrustCommand(0.0, R), MODEL, rng).thrust_norm == pytest.approx(0.5 / 39.2)
    assert setpoint_from_command(AttitudeThrustCommand(100.0, R), MODEL).thrust_norm == 1.0


@pytest.mark.parametrize(
    "cmd",
    [
        AttitudeThrustCommand(math.nan, frames.matrix_from_euler_zyx(0, 0, 0)),
        AttitudeThrustCommand(math.inf, frames.matrix_from_euler_zyx(0, 0, 0)),
        AttitudeThrustCommand(10.0, (math.nan,) * 9),
        AttitudeThrustCommand(10.0, frames.matrix_from_euler_zyx(0, 0, 0), (math.nan, 0.0, 0.0)),
    ],
)
def test_non_finite_commands_never_become_setpoints(cmd):
    with pytest.raises(InvalidSetpointError):
        setpoint_from_command(cmd, MODEL)


def test_validate_rejects_bad_setpoints():
    good = hold_setpoint(frames.matrix_from_euler_zyx(0, 0, 0), 0.5)
    validate(good)
    for bad in (
        AttitudeSetpoint((1.0, 0.01, 0.0, 0.0), None, 0.5),  # not unit
        AttitudeSetpoint(good.q_wxyz_ned_frd, None, 1.2),
        AttitudeSetpoint(good.q_wxyz_ned_frd, None, -0.1),
        AttitudeSetpoint(good.q_wxyz_ned_frd, (0.0, math.nan, 0.0), 0.5),
    ):
        with pytest.raises(InvalidSetpointError):
            validate(bad)
    tilted = hold_setpoint(frames.matrix_from_euler_zyx(0.0, math.radians(40.0), 0.0), 0.5)
    validate(tilted, math.radians(45.0))
    with pytest.raises(InvalidSetpointError, match="tilt"):
        validate(tilted, math.radians(30.0))


def test_encoded_message_fields():
    from offboard.link.mav import mavutil

    mu = mavutil()
    sender = M.MAVLink(None, srcSystem=245, srcComponent=191)
    R = frames.matrix_from_euler_zyx(0.2, 0.1, 2.0)
    sp = setpoint_from_command(AttitudeThrustCommand(25.0, R, (0.1, 0.2, -0.3)), MODEL)
    msg = encode(sender, sp, 1, 1, 123456)
    buf = msg.pack(sender)
    assert buf[0] == 0xFD  # MAVLink 2
    parser = M.MAVLink(None)
    got = parser.parse_char(buf)
    assert got.get_type() == "SET_ATTITUDE_TARGET"
    assert (got.target_system, got.target_component, got.type_mask, got.time_boot_ms) == (1, 1, 0, 123456)
    assert list(got.q) == pytest.approx(list(sp.q_wxyz_ned_frd), abs=1e-7)  # float32 on the wire
    assert abs(math.sqrt(sum(c * c for c in got.q)) - 1.0) < 1e-6  # ArduPilot's 1e-3 with room to spare
    assert (got.body_roll_rate, got.body_pitch_rate, got.body_yaw_rate) == pytest.approx((0.1, -0.2, 0.3), abs=1e-7)
    assert got.thrust == pytest.approx(25.0 / 39.2, abs=1e-7)
    hold = encode(sender, hold_setpoint(R, 0.4), 0, 0, 0)
    back = M.MAVLink(None).parse_char(hold.pack(sender))
    assert back.type_mask == 7 and back.thrust == pytest.approx(0.4)
    del mu


def test_tilt_is_checked_at_the_wire():
    R = frames.matrix_from_euler_zyx(math.radians(35.0), 0.0, 1.0)
    cmd = AttitudeThrustCommand(20.0, R)
    assert setpoint_from_command(cmd, MODEL, max_tilt_rad=math.radians(45.0))
    with pytest.raises(InvalidSetpointError, match="tilt 35.00 deg exceeds the limit 30.00 deg"):
        setpoint_from_command(cmd, MODEL, max_tilt_rad=math.radians(30.0))
