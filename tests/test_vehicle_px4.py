"""Protocol tests of the PX4 personality: exact messages, ids, fields and results over UDP."""

from __future__ import annotations

import math
import struct
import time
from collections import Counter

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.modes import PX4_HOLD, PX4_LAND, PX4_OFFBOARD, PX4_POSCTL, Px4AutoSubMode, Px4MainMode
from sim.testing import (
    VehicleThread,
    command_ack,
    drain,
    q_of_euler_ned,
    set_attitude_target,
    set_attitude_target_thrust_body,
    wait_heartbeat,
    wait_msg,
)

pytestmark = pytest.mark.timeout(60)

ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mav.MAV_CMD_DO_SET_MODE
CUSTOM = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def steps(conn, n, **sp):
    """Lockstep: send n setpoints, each answered by that step's ATTITUDE (100 Hz = every step);
    returns every message received meanwhile."""
    got = []
    for _ in range(n):
        set_attitude_target(conn, **sp)
        while True:
            m = conn.recv_match(blocking=True, timeout=2.0)
            assert m is not None, "no telemetry after a lockstep setpoint"
            got.append(m)
            if m.get_type() == "ATTITUDE":
                break
    while True:  # the rest of the last step's telemetry (lockstep stays put while the client is not idle)
        m = conn.recv_match(blocking=True, timeout=0.02)
        if m is None:
            return got
        got.append(m)


def mode_of(conn, timeout_s=3.0, cond=None):
    hb = wait_heartbeat(conn, timeout_s, cond)
    assert hb is not None
    return hb


def test_heartbeat_identity_and_boot_state():
    with VehicleThread("px4") as vt:
        hb = wait_heartbeat(vt.client)
        assert hb is not None
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.type == mav.MAV_TYPE_QUADROTOR
        assert hb.autopilot == mav.MAV_AUTOPILOT_PX4
        assert hb.base_mode & CUSTOM
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == PX4_HOLD == (Px4MainMode.AUTO << 16 | Px4AutoSubMode.LOITER << 24)
        assert hb.system_status == mav.MAV_STATE_STANDBY
        assert hb.get_header().incompat_flags == 0 and hb.get_msgbuf()[0] == 0xFD  # MAVLink 2
        ess = wait_msg(vt.client, "EXTENDED_SYS_STATE")
        assert ess.landed_state == mav.MAV_LANDED_STATE_ON_GROUND


def test_default_stream_rates_in_simulated_time():
    """One second of simulated time in lockstep (100 setpoints) carries PX4's default rates."""
    with VehicleThread("px4", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        # until its first setpoint the vehicle idles in real time: one step first, so that none of
        # the idling's telemetry is still on its way when the second of lockstep is counted
        steps(c, 1)
        time.sleep(0.1)
        drain(c)
        got = steps(c, 101)
        att = [m for m in got if m.get_type() == "ATTITUDE"]
        t0 = att[0].time_boot_ms
        window = [m for m in got if getattr(m, "time_boot_ms", None) is None or t0 < m.time_boot_ms <= t0 + 1000]
        # a step's telemetry starts with its ATTITUDE: the steps after att[0]'s are one second
        counts = Counter(m.get_type() for m in got[got.index(att[1]) :])
        assert [m.time_boot_ms - t0 for m in att[1:]] == [10 * k for k in range(1, 101)]
        assert counts["ATTITUDE"] == 100
        assert counts["ATTITUDE_QUATERNION"] == 50
        assert counts["GLOBAL_POSITION_INT"] == 50
        assert counts["LOCAL_POSITION_NED"] in (30, 31)
        assert counts["ODOMETRY"] in (30, 31)
        assert counts["ATTITUDE_TARGET"] == 10
        assert counts["TIMESYNC"] == 10
        assert counts["EXTENDED_SYS_STATE"] == 5
        assert counts["SYS_STATUS"] == 5
        assert counts["GPS_RAW_INT"] == 5
        assert counts["HEARTBEAT"] >= 1
        assert window  # timestamps are simulated time


def test_set_message_interval_100hz_gives_one_per_step_and_minus_one_stops():
    with VehicleThread("px4", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        for mid in (
            mav.MAVLINK_MSG_ID_ODOMETRY,
            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        ):
            ack = command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 10000)
            assert ack.result == mav.MAV_RESULT_ACCEPTED and ack.target_system == 255 and ack.target_component == 190
        ack = command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        ack = command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 4321, 10000)
        assert ack.result == mav.MAV_RESULT_DENIED
        steps(c, 3)
        got = steps(c, 20)
        counts = Counter(m.get_type() for m in got)
        assert counts["ODOMETRY"] == counts["ATTITUDE_QUATERNION"] == counts["LOCAL_POSITION_NED"] == 20
        assert counts["GLOBAL_POSITION_INT"] == 0
        odo = [m for m in got if m.get_type() == "ODOMETRY"]
        assert [m.time_usec - odo[0].time_usec for m in odo] == [10000 * k for k in range(20)]
        assert odo[0].frame_id == mav.MAV_FRAME_LOCAL_NED and odo[0].child_frame_id == mav.MAV_FRAME_BODY_FRD
        ack = command_ack(c, mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ODOMETRY)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        mi = wait_msg(c, "MESSAGE_INTERVAL")
        assert (mi.message_id, mi.interval_us) == (mav.MAVLINK_MSG_ID_ODOMETRY, 10000)


def test_request_message_autopilot_version_home_and_unknown():
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        ack = command_ack(c, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        av = wait_msg(c, "AUTOPILOT_VERSION")
        assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        assert av.flight_sw_version >> 24 == 1 and (av.flight_sw_version >> 16) & 0xFF == 15
        ack = command_ack(c, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        home = wait_msg(c, "HOME_POSITION")
        assert home.latitude == round(47.397742e7) and home.longitude == round(8.545594e7)
        assert home.altitude == 488000 and (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
        ack = command_ack(c, mav.MAV_CMD_REQUEST_MESSAGE, 12345)
        assert ack.result == mav.MAV_RESULT_DENIED
        ack = command_ack(c, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert wait_msg(c, "AUTOPILOT_VERSION") is not None


def test_unknown_command_is_unsupported_and_wrong_target_is_silent():
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        ack = command_ack(c, mav.MAV_CMD_DO_WINCH, 1, 2)
        assert ack.result == mav.MAV_RESULT_UNSUPPORTED
        assert (ack.target_system, ack.target_component) == (255, 190)
        assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)
        assert command_ack(c, ARM, 1, target_system=7, timeout_s=1.0) is None
        assert vt.vehicle.counters["wrong_target"] == 1 and not vt.vehicle.armed
        # broadcast target 0 is for everyone
        ack = command_ack(c, ARM, 1, target_system=0, target_component=0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED


def test_arm_disarm_in_hold_and_heartbeat_flags():
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        ack = command_ack(c, ARM, 1)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        hb = mode_of(c, cond=lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.system_status == mav.MAV_STATE_ACTIVE and hb.custom_mode == PX4_HOLD
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED  # already armed
        assert command_ack(c, ARM, 0).result == mav.MAV_RESULT_ACCEPTED
        hb = mode_of(c, cond=lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.system_status == mav.MAV_STATE_STANDBY
        assert command_ack(c, ARM, 3).result == mav.MAV_RESULT_DENIED


def test_offboard_needs_a_setpoint_stream_to_arm_and_to_switch_in_flight():
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        # disarmed: the switch is accepted without a stream ...
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0).result == mav.MAV_RESULT_ACCEPTED
        assert mode_of(c, cond=lambda m: m.custom_mode == PX4_OFFBOARD)
        # ... then arming is refused, with a STATUSTEXT, until setpoints flow
        ack = command_ack(c, ARM, 1)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        for _ in range(20):
            set_attitude_target(c, thrust=0.1)
            time.sleep(0.01)
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
    with VehicleThread("px4", spawn="hover") as vt:
        c = vt.client
        hb = mode_of(c)
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == PX4_HOLD
        ack = command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert vt.vehicle.custom_mode == PX4_HOLD


def test_statustext_explains_a_refused_arm():
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0)
        from sim.testing import command_long

        command_long(c, ARM, 1)
        st = wait_msg(c, "STATUSTEXT", 2.0)
        assert st is not None and "Arming denied" in st.text and st.severity == mav.MAV_SEVERITY_CRITICAL


def test_force_arm_and_force_disarm_in_flight():
    with VehicleThread("px4", spawn="hover") as vt:
        c = vt.client
        wait_heartbeat(c)
        ack = command_ack(c, ARM, 0)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED and vt.vehicle.armed
        assert command_ack(c, ARM, 0, 21196).result == mav.MAV_RESULT_ACCEPTED
        assert not vt.vehicle.armed
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0)
        assert command_ack(c, ARM, 1, 21196).result == mav.MAV_RESULT_ACCEPTED  # no stream, forced


def test_manual_modes_are_refused_without_rc_and_set_mode_message_is_acked():
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.MANUAL, 0).result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.POSCTL, 0).result == mav.MAV_RESULT_ACCEPTED
        assert mode_of(c, cond=lambda m: m.custom_mode == PX4_POSCTL)
        c.mav.set_mode_send(1, CUSTOM, PX4_HOLD)
        ack = wait_msg(c, "COMMAND_ACK")
        assert (ack.command, ack.result) == (mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_ACCEPTED)
        assert mode_of(c, cond=lambda m: m.custom_mode == PX4_HOLD)


def test_offboard_loss_fails_over_to_position_then_land_with_com_obl_rc_act_4():
    with VehicleThread("px4", spawn="hover", speed_up=4.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        for _ in range(10):
            set_attitude_target(c, thrust=0.4)
            time.sleep(0.005)
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0).result == mav.MAV_RESULT_ACCEPTED
        t_stop = vt.vehicle.sim_time_s
        hb = mode_of(c, 4.0, cond=lambda m: m.custom_mode == PX4_POSCTL)
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert vt.vehicle.counters["failsafe_offboard_loss"] == 1
        assert vt.vehicle.sim_time_s - t_stop >= 1.0  # COM_OF_LOSS_T = 1 s of simulated time
        c.mav.param_set_send(
            1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 4))[0], mav.MAV_PARAM_TYPE_INT32
        )
        pv = wait_msg(c, "PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OBL_RC_ACT")
        assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4
        for _ in range(10):
            set_attitude_target(c, thrust=0.4)
            time.sleep(0.005)
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0).result == mav.MAV_RESULT_ACCEPTED
        assert mode_of(c, 4.0, cond=lambda m: m.custom_mode == PX4_LAND)


def test_takeoff_hold_land_and_auto_disarm():
    with VehicleThread("px4", speed_up=8.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        assert (
            command_ack(c, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result
            == mav.MAV_RESULT_ACCEPTED
        )
        ess = wait_msg(c, "EXTENDED_SYS_STATE", 3.0, lambda m: m.landed_state == mav.MAV_LANDED_STATE_TAKEOFF)
        assert ess is not None
        mode_of(c, 8.0, cond=lambda m: m.custom_mode == PX4_HOLD)
        lp = wait_msg(c, "LOCAL_POSITION_NED")
        assert abs(lp.z - (-2.5)) < 0.2  # MIS_TAKEOFF_ALT above home
        gp = wait_msg(c, "GLOBAL_POSITION_INT")
        assert abs(gp.relative_alt - 2500) < 200
        assert (
            command_ack(c, mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result
            == mav.MAV_RESULT_ACCEPTED
        )
        assert wait_msg(c, "EXTENDED_SYS_STATE", 3.0, lambda m: m.landed_state == mav.MAV_LANDED_STATE_LANDING)
        lp = wait_msg(c, "LOCAL_POSITION_NED", 2.0, lambda m: m.z > -1.5)
        assert abs(lp.vz - 0.7) < 0.1  # MPC_LAND_SPEED
        assert wait_msg(c, "EXTENDED_SYS_STATE", 8.0, lambda m: m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND)
        mode_of(c, 8.0, cond=lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        v = vt.vehicle
        assert (v.disarmed_at_us - v.landed_since_us) * 1e-6 == pytest.approx(2.0, abs=0.011)  # COM_DISARM_LAND
        assert vt.vehicle.airframe.x[2] >= vt.vehicle.ground.z_m - 1e-9


def test_preflight_auto_disarm_after_com_disarm_prflt():
    with VehicleThread("px4", speed_up=4.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        c.mav.param_set_send(1, 1, b"COM_DISARM_PRFLT", 1.5, mav.MAV_PARAM_TYPE_REAL32)
        pv = wait_msg(c, "PARAM_VALUE", 2.0)
        assert pv.param_id == "COM_DISARM_PRFLT" and pv.param_value == 1.5
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        mode_of(c, 3.0, cond=lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        v = vt.vehicle
        assert (v.disarmed_at_us - v.armed_at_us) * 1e-6 == pytest.approx(1.5, abs=0.011)  # simulated s


def test_parameter_protocol_list_read_set():
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        c.mav.param_request_list_send(1, 1)
        seen = {}
        while True:
            pv = wait_msg(c, "PARAM_VALUE", 2.0)
            if pv is None:
                break
            seen[pv.param_index] = pv
            if len(seen) == pv.param_count:
                break
        names = {p.param_id for p in seen.values()}
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_THR_HOVER", "MAV_FWDEXTSP"} <= names
        assert sorted(seen) == list(range(len(seen)))
        by_name = {p.param_id: p for p in seen.values()}
        assert by_name["COM_OF_LOSS_T"].param_value == 1.0
        assert by_name["COM_OF_LOSS_T"].param_type == mav.MAV_PARAM_TYPE_REAL32
        assert by_name["MPC_THR_HOVER"].param_value == pytest.approx(0.4, rel=1e-6)  # 1.6 kg x 9.8 / 39.2 N
        fwd = by_name["MAV_FWDEXTSP"]
        assert fwd.param_type == mav.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", fwd.param_value))[0] == 1  # bytewise, as PX4
        c.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
        assert wait_msg(c, "PARAM_VALUE").param_id == "COM_OF_LOSS_T"
        c.mav.param_request_read_send(1, 1, b"", by_name["MPC_THR_HOVER"].param_index)
        assert wait_msg(c, "PARAM_VALUE").param_id == "MPC_THR_HOVER"
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.5, mav.MAV_PARAM_TYPE_REAL32)
        pv = wait_msg(c, "PARAM_VALUE")
        assert (pv.param_id, pv.param_value, pv.param_index) == (
            "COM_OF_LOSS_T",
            0.5,
            by_name["COM_OF_LOSS_T"].param_index,
        )
        assert vt.vehicle.params.get("COM_OF_LOSS_T") == 0.5
        c.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32)
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", math.nan, mav.MAV_PARAM_TYPE_REAL32)
        pv = wait_msg(c, "PARAM_VALUE")
        # as PX4 SITL: NaN stored and echoed, but no change notification: 0.5 stays in force
        assert math.isnan(pv.param_value) and vt.vehicle.params.get("COM_OF_LOSS_T") == 0.5
        assert vt.vehicle.counters["param_unknown"] == 1


def _target(got):
    return [m for m in got if m.get_type() == "ATTITUDE_TARGET"][-1]


def test_set_attitude_target_type_mask_bit_by_bit():
    keys = {}
    with VehicleThread("px4", spawn="hover", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        assert command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_TARGET, 10000).result == 0
        steps(c, 2, thrust=0.4)
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0).result == mav.MAV_RESULT_ACCEPTED
        rates = (0.1, -0.2, 0.3)
        t = _target(steps(c, 2, thrust=0.42, rates_frd=rates, type_mask=0))
        assert t.thrust == pytest.approx(0.42, abs=1e-6)
        assert (t.body_roll_rate, t.body_pitch_rate, t.body_yaw_rate) == pytest.approx(rates, abs=1e-6)
        assert vt.vehicle.airframe.last_thrust_n == pytest.approx(0.42 * 39.2, rel=1e-6)
        t = _target(steps(c, 1, thrust=0.42, rates_frd=rates, type_mask=1 | 4))
        assert (t.body_roll_rate, t.body_pitch_rate, t.body_yaw_rate) == pytest.approx((0.0, -0.2, 0.0), abs=1e-6)
        t = _target(steps(c, 1, thrust=0.9, rates_frd=rates, type_mask=7 | 64))
        assert t.thrust == pytest.approx(0.42, abs=1e-6)  # throttle ignored: the previous thrust
        set_attitude_target_thrust_body(c, (0.0, 0.0, -0.37), type_mask=32 | 7)
        m = wait_msg(c, "ATTITUDE_TARGET", 2.0)
        t = wait_msg(c, "ATTITUDE_TARGET", 2.0) if m.thrust != pytest.approx(0.37, abs=1e-6) else m
        assert t.thrust == pytest.approx(0.37, abs=1e-6)
        assert vt.vehicle.setpoint.thrust_n == pytest.approx(0.37 * 39.2, rel=1e-6)
        # attitude ignored: body rates only, attitude of the moment as reference
        got = steps(c, 1, q_wxyz=(0.0, 0.0, 0.0, 0.0), thrust=0.4, rates_frd=(0.0, 0.0, 0.5), type_mask=128)
        assert vt.vehicle.setpoint.R_enu_from_flu_d is None
        assert _target(got).body_yaw_rate == pytest.approx(0.5, abs=1e-6)
        keys = dict(vt.vehicle.counters)
    assert keys["setpoint_accepted"] >= 8


def test_setpoints_are_applied_only_in_offboard():
    with VehicleThread("px4", spawn="hover", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        steps(c, 30, thrust=0.9)  # in HOLD: keeps the stream alive, not flown
        assert vt.vehicle.counters["setpoint_not_applied"] == 30
        assert abs(vt.vehicle.pos_ned_m()[2]) < 0.05


def test_thrust_maps_through_max_thrust_and_attitude_follows_q():
    """0.4 normalized is the true hover (1.6 kg, 39.2 N full scale); 0.5 climbs at
    (19.6 - 15.68 + 0.16) / 1.6 = 2.55 m/s^2; q rolls and yaws the vehicle in NED/FRD."""
    with VehicleThread("px4", spawn="hover", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        steps(c, 2, thrust=0.4)
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0).result == mav.MAV_RESULT_ACCEPTED
        got = steps(c, 50, thrust=0.4)
        lp = [m for m in got if m.get_type() == "LOCAL_POSITION_NED"][-1]
        assert abs(lp.vz) < 0.1
        v0 = vt.vehicle.airframe.x[5]
        steps(c, 50, thrust=0.5)
        assert (vt.vehicle.airframe.x[5] - v0) / 0.5 == pytest.approx(2.55, rel=0.05)
        q = q_of_euler_ned(0.1, 0.0, 0.5)
        got = steps(c, 80, q_wxyz=q, thrust=0.42, type_mask=7)
        att = [m for m in got if m.get_type() == "ATTITUDE"][-1]
        assert att.roll == pytest.approx(0.1, abs=0.01)
        assert att.yaw == pytest.approx(0.5, abs=0.01)
        aq = [m for m in got if m.get_type() == "ATTITUDE_QUATERNION"][-1]
        assert sum(a * b for a, b in zip((aq.q1, aq.q2, aq.q3, aq.q4), q)) == pytest.approx(1.0, abs=1e-3)


def test_lockstep_advances_exactly_one_period_per_setpoint_and_idles_in_real_time():
    with VehicleThread("px4", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        steps(c, 1)
        n0 = vt.vehicle.step_count
        got = steps(c, 25)
        assert vt.vehicle.step_count == n0 + 25
        att = [m for m in got if m.get_type() == "ATTITUDE"]
        assert att[-1].time_boot_ms - att[0].time_boot_ms == 240
        assert all(b.time_boot_ms - a.time_boot_ms == 10 for a, b in zip(att, att[1:]))
        # the client goes quiet: after lockstep_idle_s (1 s in tests) real time takes over
        time.sleep(1.2)
        t_sim0, t_wall0 = vt.vehicle.sim_time_s, time.monotonic()
        hbs = [wait_heartbeat(c, 2.0) for _ in range(2)]
        assert all(hbs)
        rate = (vt.vehicle.sim_time_s - t_sim0) / (time.monotonic() - t_wall0)
        assert 0.5 < rate < 1.3  # about real time (not frozen, not racing); the host stalls now and then
        # a setpoint for another system is not ours: counted, not flown
        set_attitude_target(c, target_system=9, thrust=0.9)
        assert wait_heartbeat(c, 2.0) is not None
        assert vt.vehicle.counters["wrong_target"] == 1 and vt.vehicle.counters["setpoint_accepted"] == 26


def test_timesync_reply_carries_simulated_time():
    with VehicleThread("px4", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        steps(c, 10)
        c.mav.timesync_send(0, 123456789)
        ts = wait_msg(c, "TIMESYNC", 2.0, lambda m: m.ts1 == 123456789)
        assert ts.tc1 == vt.vehicle.time_usec * 1000
        own = wait_msg(c, "TIMESYNC", 3.0, lambda m: m.tc1 == 0)
        assert own is not None


def test_global_position_gps_sys_status_and_home_agree():
    with VehicleThread("px4") as vt:
        c = vt.client
        wait_heartbeat(c)
        gp = wait_msg(c, "GLOBAL_POSITION_INT")
        assert (gp.lat, gp.lon, gp.alt, gp.relative_alt) == (round(47.397742e7), round(8.545594e7), 488000, 0)
        gps = wait_msg(c, "GPS_RAW_INT")
        assert gps.fix_type == mav.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible >= 8
        ss = wait_msg(c, "SYS_STATUS")
        for bit in (
            mav.MAV_SYS_STATUS_SENSOR_GPS,
            mav.MAV_SYS_STATUS_PREARM_CHECK,
            mav.MAV_SYS_STATUS_SENSOR_3D_GYRO,
            mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
            mav.MAV_SYS_STATUS_SENSOR_3D_MAG,
        ):
            assert ss.onboard_control_sensors_present & bit and ss.onboard_control_sensors_health & bit
        assert 14.0 < ss.voltage_battery / 1000.0 <= 16.8
        bs = wait_msg(c, "BATTERY_STATUS", 4.0)
        assert bs.voltages[0] == ss.voltage_battery and bs.battery_remaining > 90


def test_hover_spawn_is_the_papers_initial_state_and_holds():
    with VehicleThread("px4", spawn="hover", speed_up=5.0) as vt:
        c = vt.client
        hb = wait_heartbeat(c)
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == PX4_HOLD
        assert wait_msg(c, "EXTENDED_SYS_STATE").landed_state == mav.MAV_LANDED_STATE_IN_AIR
        time.sleep(0.8)  # 4 s of simulated time
        drain(c)
        lp = wait_msg(c, "LOCAL_POSITION_NED")
        assert math.hypot(lp.x, lp.y) < 0.05 and abs(lp.z) < 0.05
        home = vt.vehicle.home
        assert home.pos_ned_m == (0.0, 0.0, 5.0)
        gp = wait_msg(c, "GLOBAL_POSITION_INT")
        assert abs(gp.relative_alt - 5000) < 60


def test_ground_stops_a_fall_and_reports_touchdown():
    with VehicleThread("px4", spawn="hover", speed_up=5.0, vehicle_keys={"ground_below_hover_m": 2.0}) as vt:
        c = vt.client
        wait_heartbeat(c)
        assert command_ack(c, ARM, 0, 21196).result == mav.MAV_RESULT_ACCEPTED
        ess = wait_msg(c, "EXTENDED_SYS_STATE", 3.0, lambda m: m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND)
        assert ess is not None
        lp = wait_msg(c, "LOCAL_POSITION_NED")
        assert lp.z == pytest.approx(2.0, abs=1e-6) and lp.vz == 0.0
        assert vt.vehicle.ground.touchdowns == 1
        time.sleep(0.3)
        assert vt.vehicle.airframe.x[2] == pytest.approx(vt.vehicle.ground.z_m, abs=1e-9)


def _pos_target(c, mask, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw=0.0, frame=mav.MAV_FRAME_LOCAL_NED):
    c.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, *pos, *vel, 0.0, 0.0, 0.0, yaw, 0.0)


def test_set_position_target_local_ned_position_and_velocity_in_offboard():
    POS_ONLY = 8 | 16 | 32 | 64 | 128 | 256 | 2048  # velocity, acceleration, yaw rate ignored
    VEL_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 2048
    with VehicleThread("px4", spawn="hover", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)

        def run(n, **kw):
            got = []
            for _ in range(n):
                _pos_target(c, **kw)
                while True:
                    m = c.recv_match(blocking=True, timeout=2.0)
                    assert m is not None
                    got.append(m)
                    if m.get_type() == "ATTITUDE":
                        break
            return got

        run(5, mask=POS_ONLY)
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0).result == mav.MAV_RESULT_ACCEPTED
        got = run(600, mask=POS_ONLY, pos=(1.0, -0.5, -1.0), yaw=0.3)  # 6 s: north 1, west 0.5, up 1
        lp = [m for m in got if m.get_type() == "LOCAL_POSITION_NED"][-1]
        att = [m for m in got if m.get_type() == "ATTITUDE"][-1]
        assert (lp.x, lp.y, lp.z) == pytest.approx((1.0, -0.5, -1.0), abs=0.05)
        assert att.yaw == pytest.approx(0.3, abs=0.02)
        got = run(300, mask=VEL_ONLY, vel=(0.5, 0.0, 0.0), yaw=0.3)
        lp = [m for m in got if m.get_type() == "LOCAL_POSITION_NED"][-1]
        assert lp.vx == pytest.approx(0.5, abs=0.05) and abs(lp.vz) < 0.05
        n = vt.vehicle.counters["setpoint_accepted"]
        _pos_target(c, mask=POS_ONLY, frame=mav.MAV_FRAME_BODY_OFFSET_NED)
        _pos_target(c, mask=POS_ONLY, pos=(math.nan, 0.0, 0.0))
        time.sleep(0.2)
        assert vt.vehicle.counters["position_target_frame"] == 1
        assert vt.vehicle.counters["position_target_non_finite"] == 1
        assert vt.vehicle.counters["setpoint_accepted"] == n


def test_without_gps_fix_hold_is_refused_and_offboard_arms_with_a_stream():
    with VehicleThread("px4", vehicle_keys={"gps_fix": False}) as vt:
        c = vt.client
        hb = wait_heartbeat(c)
        assert hb.custom_mode == PX4_POSCTL
        assert wait_msg(c, "GPS_RAW_INT", 2.0).fix_type == mav.GPS_FIX_TYPE_NO_FIX
        assert (
            command_ack(c, SET_MODE, CUSTOM, Px4MainMode.AUTO, Px4AutoSubMode.LOITER).result
            == mav.MAV_RESULT_TEMPORARILY_REJECTED
        )
        for _ in range(10):
            set_attitude_target(c, thrust=0.1)
            time.sleep(0.01)
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0).result == mav.MAV_RESULT_ACCEPTED
        for _ in range(10):
            set_attitude_target(c, thrust=0.1)
            time.sleep(0.01)
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED


def test_body_rates_only_setpoint_turns_at_the_commanded_rate():
    with VehicleThread("px4", spawn="hover", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        steps(c, 2, thrust=0.4)
        assert command_ack(c, SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0).result == mav.MAV_RESULT_ACCEPTED
        got = steps(c, 20, q_wxyz=(0, 0, 0, 0), thrust=0.4, rates_frd=(0.0, 0.0, 0.5), type_mask=128)
        yaw0 = [m for m in got if m.get_type() == "ATTITUDE"][-1].yaw
        got = steps(c, 100, q_wxyz=(0, 0, 0, 0), thrust=0.4, rates_frd=(0.0, 0.0, 0.5), type_mask=128)
        att = [m for m in got if m.get_type() == "ATTITUDE"][-1]
        assert att.yaw - yaw0 == pytest.approx(0.5, abs=0.01)  # 1 s at 0.5 rad/s, FRD z = NED yaw
        assert att.yawspeed == pytest.approx(0.5, abs=0.01)
        assert abs(att.roll) < 0.01 and abs(att.pitch) < 0.01
