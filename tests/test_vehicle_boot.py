"""The simulated vehicle's cold boot (sim.boot, `offboard vehicle --boot S`): the estimate converges
from an offset, arming is refused with the autopilot's reason until then, SYS_STATUS /
ESTIMATOR_STATUS / EKF_STATUS_REPORT say so, and ODOMETRY.reset_counter counts the jumps."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.boot import EKF_FLAGS_CONVERGING, EKF_FLAGS_GOOD, PX4_FLAGS_CONVERGING, PX4_FLAGS_GOOD, Boot, BootParams
from sim.testing import VehicleThread, command_ack, command_long, wait_msg

pytestmark = pytest.mark.timeout(60)
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK


def test_the_estimate_converges_with_a_reset_then_only_jumps_when_told():
    p = BootParams(converge_s=4.0, offset_enu_m=(0.0, 0.0, 4.0), tau_s=1.5, reset_at_s=(2.0,), reset_after_arming_s=3.0)
    b = Boot(p, "px4")
    assert b.offset_enu_m(0.0) == (0.0, 0.0, 4.0) and b.report(0.0).reset_counter == 0
    before, after = b.offset_enu_m(1.999)[2], b.offset_enu_m(2.0)[2]
    assert before == pytest.approx(4.0 * math.exp(-1.999 / 1.5)) and after == pytest.approx(before / 4, rel=1e-3)
    assert before - after > 0.5  # a jump the runner sees on either autopilot
    assert (
        b.report(2.0).reset_counter == 1
        and b.report(2.0).prearm_failure == "Preflight Fail: height estimate not stable"
    )
    assert b.report(1.0).px4_flags == PX4_FLAGS_CONVERGING and b.report(1.0).ekf_flags == EKF_FLAGS_CONVERGING
    done = b.report(4.0)
    assert b.offset_enu_m(4.0) == (0.0, 0.0, 0.0) and done.prearm_failure is None
    assert (done.px4_flags, done.ekf_flags, done.reset_counter) == (PX4_FLAGS_GOOD, EKF_FLAGS_GOOD, 1)
    b.on_armed(5.0)
    assert b.offset_enu_m(7.99) == (0.0, 0.0, 0.0) and b.offset_enu_m(8.0) == (0.0, 0.0, 1.0)
    assert b.report(8.0).reset_counter == 2


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_booting_vehicle_refuses_to_arm_with_its_reason_until_it_has_converged(personality):
    vt = VehicleThread(personality)
    vt.opts["boot"] = BootParams(converge_s=1.5, tau_s=0.5, reset_at_s=(0.75,))
    with vt:
        c = vt.client
        assert wait_msg(c, "HEARTBEAT") is not None
        estimator = (
            mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS if personality == "px4" else mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT
        )
        for msg_id in (estimator, mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            assert command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 50_000).result == mav.MAV_RESULT_ACCEPTED
        lpn = wait_msg(c, "LOCAL_POSITION_NED")
        assert lpn is not None and lpn.z < -1.0  # the estimate starts metres above the truth (on the ground)
        ss = wait_msg(c, "SYS_STATUS")
        assert ss.onboard_control_sensors_present & PREARM and not ss.onboard_control_sensors_health & PREARM
        if personality == "px4":
            assert wait_msg(c, "ESTIMATOR_STATUS").flags == PX4_FLAGS_CONVERGING
            want, text = mav.MAV_RESULT_TEMPORARILY_REJECTED, "Preflight Fail: height estimate not stable"
        else:
            assert wait_msg(c, "EKF_STATUS_REPORT").flags == EKF_FLAGS_CONVERGING
            want, text = mav.MAV_RESULT_FAILED, "PreArm: EKF3 still initialising"
        command_long(c, ARM, 1)
        got = [wait_msg(c, ["STATUSTEXT", "COMMAND_ACK"]) for _ in range(2)]  # the reason, then the ACK
        assert [m.get_type() for m in got] == ["STATUSTEXT", "COMMAND_ACK"]
        assert got[0].text == text and got[1].result == want
        ss = wait_msg(c, "SYS_STATUS", timeout_s=3.0, cond=lambda m: m.onboard_control_sensors_health & PREARM)
        assert ss is not None  # converged: the pre-arm bit turns healthy
        lpn = wait_msg(c, "LOCAL_POSITION_NED")
        assert abs(lpn.z) < 0.01
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        if personality == "px4":
            assert command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ODOMETRY, 50_000).result == 0
            assert wait_msg(c, "ODOMETRY").reset_counter == 1
