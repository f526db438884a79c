"""offboard.link.health: readiness to arm from SYS_STATUS / ESTIMATOR_STATUS / EKF_STATUS_REPORT /
pre-arm STATUSTEXTs, and estimator resets (ODOMETRY.reset_counter, LOCAL_POSITION_NED jumps)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.health import MAX_JUMP_GAP_S, POSITION_JUMP_M, Health, position_jump_m
from sim import streams
from sim.boot import EKF_FLAGS_CONVERGING, EKF_FLAGS_GOOD, PX4_FLAGS_CONVERGING, PX4_FLAGS_GOOD

PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK


def sys_status(present: int, health: int):
    return mav.MAVLink_sys_status_message(present, present, health, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def statustext(text: str):
    return mav.MAVLink_statustext_message(mav.MAV_SEVERITY_CRITICAL, text.encode())


def estimator_status(flags: int):
    return mav.MAVLink_estimator_status_message(0, flags, 0, 0, 0, 0, 0, 0, 0, 0)


def ekf(flags: int):
    return mav.MAVLink_ekf_status_report_message(flags, 0, 0, 0, 0, 0)


def odometry(reset_counter: int):
    nan21 = (math.nan,) + (0.0,) * 20
    return mav.MAVLink_odometry_message(
        0, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, 0, 0, 0, (1, 0, 0, 0), 0, 0, 0, 0, 0, 0, nan21, nan21,
        reset_counter, 0, 100,
    )  # fmt: skip


def lpn(t_s: float, pos_ned, vel_ned=(0.0, 0.0, 0.0)):
    return mav.MAVLink_local_position_ned_message(int(round(t_s * 1e3)), *pos_ned, *vel_ned)


def test_px4_is_ready_when_the_pre_arm_bit_is_healthy_and_the_estimate_complete():
    h = Health()
    assert h.readiness(ardupilot=False).reason == "no SYS_STATUS yet"
    present = streams.sensors_present(True)
    h.handle(sys_status(present, streams.sensors_health(True, prearm_ok=False)), 0.0)
    assert h.readiness(False).reason == "pre-arm checks failing (SYS_STATUS)"
    h.handle(estimator_status(PX4_FLAGS_CONVERGING), 0.1)
    r = h.readiness(False)
    assert (
        not r.ready and "ESTIMATOR_STATUS flags 0xe5 lack ESTIMATOR_VELOCITY_HORIZ, ESTIMATOR_POS_HORIZ_REL" in r.reason
    )
    h.handle(statustext("Preflight Fail: height estimate not stable"), 0.2)
    assert h.readiness(False).reason.startswith('"Preflight Fail: height estimate not stable"; pre-arm checks')
    h.handle(sys_status(present, streams.sensors_health(True)), 0.3)
    assert not h.readiness(False).ready  # the estimator still lacks horizontal position
    h.handle(estimator_status(PX4_FLAGS_GOOD), 0.4)
    assert h.readiness(False).ready


def test_px4_needs_the_pre_arm_bit_even_when_present_does_not_carry_it():
    """PX4 SIH (the recording) never sets the bit in `present`: only health counts."""
    h = Health()
    h.handle(sys_status(0x300400D, 0x2320883F), 0.0)
    assert h.readiness(False).reason == "pre-arm checks failing (SYS_STATUS)"
    h.handle(sys_status(0x300400D, 0x3320883F), 0.2)
    assert h.readiness(False).ready


def test_ardupilot_readiness_from_the_ekf_and_its_prearm_text():
    h = Health()
    r = h.readiness(ardupilot=True)
    assert not r.ready and r.reason == "no EKF_STATUS_REPORT yet"
    h.handle(statustext("PreArm: EKF3 still initialising"), 0.0)
    h.handle(statustext("EKF3 IMU0 initialised"), 0.05)  # not a pre-arm text: not the reason
    h.handle(ekf(EKF_FLAGS_CONVERGING), 0.1)
    r = h.readiness(True)
    assert r.reason.startswith('"PreArm: EKF3 still initialising"; EKF_STATUS_REPORT flags 0xa5 lack')
    assert "show EKF_CONST_POS_MODE" in r.reason
    h.handle(ekf(EKF_FLAGS_GOOD), 0.2)
    assert h.readiness(True).ready  # no SYS_STATUS: the EKF alone decides
    # ArduPilot puts the pre-arm bit in `present`: then its health counts too
    h.handle(sys_status(PREARM, 0), 0.3)
    assert h.readiness(True).reason == '"PreArm: EKF3 still initialising"; pre-arm checks failing (SYS_STATUS)'
    h.handle(sys_status(PREARM, PREARM), 0.4)
    assert h.readiness(True).ready
    h.handle(ekf(EKF_FLAGS_GOOD | mav.EKF_GPS_GLITCHING), 0.5)
    assert "show EKF_GPS_GLITCHING" in h.readiness(True).reason


def test_odometry_reset_counter_changes_are_resets():
    h = Health()
    for i, n in enumerate([3, 3, 4, 4, 6]):
        h.handle(odometry(n), float(i))
    assert [(r.rx_s, r.detail) for r in h.resets] == [
        (2.0, "ODOMETRY.reset_counter 3 -> 4"),
        (4.0, "ODOMETRY.reset_counter 4 -> 6"),
    ]
    h.handle(lpn(10.0, (0, 0, 0)), 10.0)
    h.handle(lpn(10.02, (0, 0, 5)), 10.02)
    assert len(h.resets) == 2  # jumps count only when told to (no ODOMETRY)


def test_local_position_jumps_are_resets_when_there_is_no_reset_counter():
    h = Health(jumps_count=True)
    h.handle(lpn(1.00, (0.0, 0.0, -1.0), (2.0, 0.0, 0.0)), 1.0)
    h.handle(lpn(1.02, (0.04, 0.0, -1.0), (2.0, 0.0, 0.0)), 1.02)  # moving at 2 m/s: no jump
    h.handle(lpn(1.04, (0.08 + 0.45, 0.0, -1.0), (2.0, 0.0, 0.0)), 1.04)  # 0.45 m off: below the threshold
    assert h.resets == []
    h.handle(lpn(1.06, (0.57 + 0.6, 0.0, -1.0), (2.0, 0.0, 0.0)), 1.06)
    assert len(h.resets) == 1 and h.resets[0].detail.startswith("LOCAL_POSITION_NED jumped 0.60 m (ENU +0.00, +0.60")
    h.handle(odometry(1), 2.0)
    h.handle(odometry(2), 2.1)
    assert len(h.resets) == 1  # the counter is ignored when jumps count


def test_position_jump_is_measured_against_the_velocity_prediction():
    a = (0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert position_jump_m(a, (0.1, (0.1, 0.0, 0.0), (1.0, 0.0, 0.0))) == pytest.approx(0.0)
    assert position_jump_m(a, (0.1, (0.1, 0.0, POSITION_JUMP_M), (1.0, 0.0, 0.0))) == pytest.approx(POSITION_JUMP_M)
    assert position_jump_m(a, (MAX_JUMP_GAP_S + 0.01, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0))) is None  # too far apart
    assert position_jump_m(a, (-0.01, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0))) is None  # out of order
