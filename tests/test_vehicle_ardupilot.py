"""Protocol tests of the ArduPilot Copter personality over TCP, with pymavlink as MAVProxy-style
scripts use it: GUIDED_NOGPS, GUID_OPTIONS=8, arm, climb with SET_ATTITUDE_TARGET, GUID_TIMEOUT."""

from __future__ import annotations

import math
import time
from collections import Counter
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import loading as config
from offboard.link.modes import CopterMode
from sim.server_socket import SocketSpec, Transport
from sim.testing import (
    VehicleThread,
    command_ack,
    drain,
    free_port,
    latest,
    q_of_euler_ned,
    set_attitude_target,
    until,
    wait_heartbeat,
    wait_msg,
)
from sim.vehicle import Vehicle, VehicleOptions

pytestmark = pytest.mark.timeout(60)

ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
CUSTOM = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARDU_CFG = Path(__file__).resolve().parent.parent / "configs" / "ardupilot-sitl.toml"
LOOPBACK = "127.0.0.1"


def set_mode(c, mode: int):
    """MAVProxy's way: the SET_MODE message, acknowledged with command = 11 (its message id)."""
    c.mav.set_mode_send(1, CUSTOM, int(mode))
    return wait_msg(c, "COMMAND_ACK", 3.0, lambda m: m.command == mav.MAVLINK_MSG_ID_SET_MODE)


def set_param(c, name: str, value: float, ptype: int):
    c.mav.param_set_send(1, 1, name.encode(), float(value), ptype)
    return wait_msg(c, "PARAM_VALUE", 3.0, lambda m: m.param_id == name)


def request_all_streams(c, rate_hz: int = 50):
    c.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_ALL, rate_hz, 1)


def test_boots_in_stabilize_and_sends_only_heartbeat_until_streams_are_requested():
    with VehicleThread("ardupilot") as vt:
        c = vt.client
        hb = wait_heartbeat(c)
        assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == mav.MAV_TYPE_QUADROTOR
        assert hb.custom_mode == CopterMode.STABILIZE and hb.system_status == mav.MAV_STATE_STANDBY
        assert hb.base_mode & CUSTOM and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        seen = Counter()
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            m = c.recv_match(blocking=True, timeout=0.1)
            if m is not None:
                seen[m.get_type()] += 1
        assert set(seen) == {"HEARTBEAT"}
        c.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_EXTRA1, 20, 1)
        att = wait_msg(c, "ATTITUDE", 2.0)
        assert att is not None
        assert wait_msg(c, "GLOBAL_POSITION_INT", 0.5) is None
        c.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_POSITION, 10, 1)
        gp = wait_msg(c, "GLOBAL_POSITION_INT", 2.0)
        assert gp is not None and gp.relative_alt == 0
        c.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_ALL, 0, 0)
        time.sleep(0.2)
        drain(c)
        assert wait_msg(c, ["ATTITUDE", "GLOBAL_POSITION_INT"], 0.5) is None
        ack = command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20000)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert wait_msg(c, "ATTITUDE_QUATERNION", 2.0) is not None


def test_modes_by_set_mode_message_and_do_set_mode():
    with VehicleThread("ardupilot") as vt:
        c = vt.client
        wait_heartbeat(c)
        ack = set_mode(c, CopterMode.GUIDED_NOGPS)
        assert (ack.result, ack.target_system, ack.target_component) == (mav.MAV_RESULT_ACCEPTED, 255, 190)
        assert wait_heartbeat(c, 2.0, lambda m: m.custom_mode == CopterMode.GUIDED_NOGPS)
        assert set_mode(c, CopterMode.AUTO).result == mav.MAV_RESULT_FAILED
        ack = command_ack(c, mav.MAV_CMD_DO_SET_MODE, CUSTOM, CopterMode.GUIDED)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        hb = wait_heartbeat(c, 2.0, lambda m: m.custom_mode == CopterMode.GUIDED)
        assert hb.base_mode & mav.MAV_MODE_FLAG_GUIDED_ENABLED
        assert command_ack(c, mav.MAV_CMD_DO_WINCH, 1).result == mav.MAV_RESULT_UNSUPPORTED


def test_arming_rules():
    with VehicleThread("ardupilot") as vt:
        c = vt.client
        wait_heartbeat(c)
        set_mode(c, CopterMode.LAND)
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_FAILED
        assert command_ack(c, ARM, 1, 2989).result == mav.MAV_RESULT_ACCEPTED  # forced
        assert command_ack(c, ARM, 0).result == mav.MAV_RESULT_ACCEPTED  # landed: allowed
        set_mode(c, CopterMode.GUIDED_NOGPS)
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        hb = wait_heartbeat(c, 2.0, lambda m: m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.system_status == mav.MAV_STATE_ACTIVE
    with VehicleThread("ardupilot", spawn="hover") as vt:
        c = vt.client
        hb = wait_heartbeat(c)
        assert hb.custom_mode == CopterMode.GUIDED and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert command_ack(c, ARM, 0).result == mav.MAV_RESULT_FAILED  # in the air
        assert command_ack(c, ARM, 0, 21196).result == mav.MAV_RESULT_ACCEPTED


def _stream_thrust_for(vt: VehicleThread, thrust: float, sim_s: float) -> None:
    """SET_ATTITUDE_TARGET at ~50 Hz of wall time until the vehicle's own clock has advanced by
    sim_s: in simulated time, so that a loaded machine (the vehicle thread behind its pace) flies
    the same seconds."""
    v = vt.vehicle
    t_end = v.sim_time_s + sim_s
    wall_limit = time.monotonic() + 30.0
    while v.sim_time_s < t_end and time.monotonic() < wall_limit:
        set_attitude_target(vt.client, thrust=thrust)
        time.sleep(0.02)
    assert v.sim_time_s >= t_end, "the vehicle's clock did not advance"


def _position_now(vt: VehicleThread):
    """The first LOCAL_POSITION_NED stamped at or after the vehicle's time now: on a loaded machine
    the TCP stream still carries older samples after a drain (the vehicle's send buffer)."""
    now_ms = vt.vehicle.time_boot_ms
    return latest(vt.client, "LOCAL_POSITION_NED", 5.0, lambda m: m.time_boot_ms >= now_ms)


def test_guided_nogps_thrust_is_a_climb_rate_without_guid_options():
    """0.5 holds the ground / altitude; 0.7 climbs at 0.4 * WPNAV_SPEED_UP (2.5 m/s) = 1.0 m/s."""
    with VehicleThread("ardupilot", speed_up=4.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        request_all_streams(c)
        assert set_mode(c, CopterMode.GUIDED_NOGPS).result == mav.MAV_RESULT_ACCEPTED
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        _stream_thrust_for(vt, 0.5, 2.0)
        assert vt.vehicle.landed and abs(vt.vehicle.airframe.x[2]) < 1e-9
        _stream_thrust_for(vt, 0.7, 4.0)
        lp = _position_now(vt)
        assert lp.vz == pytest.approx(-1.0, abs=0.1)
        _stream_thrust_for(vt, 0.5, 4.0)
        lp = _position_now(vt)
        assert abs(lp.vz) < 0.1 and lp.z < -2.0


def test_guid_options_8_makes_thrust_thrust_and_climbs():
    with VehicleThread("ardupilot", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        pv = set_param(c, "GUID_OPTIONS", 8, mav.MAV_PARAM_TYPE_INT32)
        assert (pv.param_value, pv.param_type) == (8.0, mav.MAV_PARAM_TYPE_INT32)  # C cast, as ArduPilot
        set_mode(c, CopterMode.GUIDED_NOGPS)
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        request_all_streams(c, 100)
        for _ in range(100):  # 1 s simulated at 0.5 normalized = 19.6 N against 15.68 N of weight
            set_attitude_target(c, thrust=0.5)
            wait_msg(c, "ATTITUDE", 2.0)
        x = vt.vehicle.airframe.x
        assert x[5] == pytest.approx(2.55, rel=0.08)
        assert vt.vehicle.setpoint.thrust_n == pytest.approx(19.6, rel=1e-6)
        assert not vt.vehicle.landed


def test_body_rates_all_or_none_non_unit_quaternion_holds_and_stabilize_ignores():
    with VehicleThread("ardupilot", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        request_all_streams(c, 50)
        set_attitude_target(c, thrust=0.5)
        time.sleep(0.2)
        assert vt.vehicle.counters["setpoint_not_in_guided"] == 1
        set_param(c, "GUID_OPTIONS", 8, mav.MAV_PARAM_TYPE_INT32)
        set_mode(c, CopterMode.GUIDED_NOGPS)
        q = q_of_euler_ned(0.0, 0.0, 0.3)
        set_attitude_target(c, q_wxyz=q, thrust=0.3, type_mask=7)
        assert until(lambda: vt.vehicle.setpoint is not None)
        assert vt.vehicle.setpoint.thrust_norm == pytest.approx(0.3)
        set_attitude_target(c, q_wxyz=q, thrust=0.2, type_mask=1)  # partial rates: dropped
        set_attitude_target(c, q_wxyz=(0.9, 0.0, 0.0, 0.0), thrust=0.1, type_mask=7)  # |q| = 0.9: dropped
        set_attitude_target(c, q_wxyz=q, thrust=0.3, type_mask=64)  # throttle ignored: dropped
        time.sleep(0.2)
        assert vt.vehicle.setpoint.thrust_norm == pytest.approx(0.3)  # the previous setpoint holds
        assert vt.vehicle.counters["setpoint_partial_rates"] == 1
        assert vt.vehicle.counters["setpoint_non_unit_quaternion"] == 1
        assert vt.vehicle.counters["setpoint_throttle_ignored"] == 1
        set_attitude_target(c, q_wxyz=q, thrust=0.3, rates_frd=(0.1, 0.2, 0.3), type_mask=0)
        assert until(lambda: vt.vehicle.setpoint.type_mask == 0)
        assert vt.vehicle.setpoint.rate_flu_rad_s_d == pytest.approx((0.1, -0.2, -0.3), abs=1e-6)


def test_guid_timeout_levels_and_holds_altitude():
    with VehicleThread("ardupilot", spawn="hover", speed_up=4.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        request_all_streams(c, 20)
        pv = set_param(c, "GUID_TIMEOUT", 1.0, mav.MAV_PARAM_TYPE_REAL32)
        assert pv.param_value == 1.0
        assert set_mode(c, CopterMode.GUIDED_NOGPS).result == mav.MAV_RESULT_ACCEPTED
        q = q_of_euler_ned(0.15, 0.0, 0.0)
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            set_attitude_target(c, q_wxyz=q, thrust=0.5, type_mask=7)
            time.sleep(0.02)
        att = latest(c, "ATTITUDE", 1.0)
        assert att.roll == pytest.approx(0.15, abs=0.02)
        att = wait_msg(c, "ATTITUDE", 3.0, lambda m: abs(m.roll) < 0.01)
        assert att is not None and att.time_boot_ms - vt.vehicle.last_setpoint_us / 1000 >= 1000  # GUID_TIMEOUT
        assert vt.vehicle.counters["guided_timeout"] == 1
        time.sleep(0.5)
        lp = latest(c, "LOCAL_POSITION_NED", 1.0)
        assert abs(lp.vz) < 0.05
        assert wait_heartbeat(c, 2.0).custom_mode == CopterMode.GUIDED_NOGPS


def test_land_mode_descends_lands_and_disarms():
    with VehicleThread("ardupilot", spawn="hover", speed_up=6.0, vehicle_keys={"ground_below_hover_m": 1.5}) as vt:
        c = vt.client
        wait_heartbeat(c)
        request_all_streams(c, 10)
        assert set_mode(c, CopterMode.LAND).result == mav.MAV_RESULT_ACCEPTED
        lp = wait_msg(c, "LOCAL_POSITION_NED", 3.0, lambda m: m.z > 0.7)
        assert lp.vz == pytest.approx(0.5, abs=0.08)  # LAND_SPEED 50 cm/s
        hb = wait_heartbeat(c, 5.0, lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb.custom_mode == CopterMode.LAND
        ess = wait_msg(c, "EXTENDED_SYS_STATE", 2.0)
        assert ess.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        assert vt.vehicle.airframe.x[2] == pytest.approx(vt.vehicle.ground.z_m, abs=1e-9)


def test_auto_disarm_after_disarm_delay_landed():
    with VehicleThread("ardupilot", speed_up=5.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        pv = set_param(c, "DISARM_DELAY", 2, mav.MAV_PARAM_TYPE_INT8)
        assert pv.param_value == 2.0 and pv.param_type == mav.MAV_PARAM_TYPE_INT8
        set_mode(c, CopterMode.GUIDED_NOGPS)
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        assert wait_heartbeat(c, 3.0, lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        v = vt.vehicle
        assert (v.disarmed_at_us - v.armed_at_us) * 1e-6 == pytest.approx(2.0, abs=0.011)  # simulated s
    with VehicleThread("ardupilot") as vt:
        assert vt.vehicle.params.get("DISARM_DELAY") == 10  # the default


def test_guided_takeoff_climbs_to_param7_then_holds():
    with VehicleThread("ardupilot", speed_up=6.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        request_all_streams(c, 10)
        set_mode(c, CopterMode.GUIDED)
        assert (
            command_ack(c, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0).result == mav.MAV_RESULT_FAILED
        )  # disarmed
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        assert command_ack(c, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0).result == mav.MAV_RESULT_ACCEPTED
        lp = wait_msg(c, "LOCAL_POSITION_NED", 5.0, lambda m: abs(m.z + 2.0) < 0.1 and abs(m.vz) < 0.1)
        assert lp is not None
        time.sleep(0.5)  # then it holds there
        lp = latest(c, "LOCAL_POSITION_NED", 1.0)
        assert lp.z == pytest.approx(-2.0, abs=0.1) and abs(lp.vz) < 0.1


# ---- GUIDED's take-off and position targets on the ground, stepped in process ----------------------


def _armed_in_guided_on_the_ground() -> Vehicle:
    """The simulated ArduPilot on the ground, GUIDED and armed, stepped by the test (no client)."""
    opts = VehicleOptions(
        personality="ardupilot", server_socket=SocketSpec(Transport.UDP, (LOOPBACK, 0), (LOOPBACK, free_port()))
    )
    v = Vehicle(config.load(ARDU_CFG), opts).start()
    v.handle(mav.MAVLink_set_mode_message(1, CUSTOM, int(CopterMode.GUIDED)))
    v.handle(mav.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert v.armed and v.landed and v.custom_mode == CopterMode.GUIDED
    return v


def _position_target_up(v: Vehicle, up_m: float):
    """Our baseline's message: position, velocity, acceleration and yaw (yaw rate ignored), LOCAL_NED."""
    n, e, d = v.pos_ned_m()
    return mav.MAVLink_set_position_target_local_ned_message(
        v.time_boot_ms, 1, 1, mav.MAV_FRAME_LOCAL_NED, mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        n, e, d - up_m, 0, 0, -0.5, 0, 0, 0, 0, 0,
    )  # fmt: skip


def test_guided_takeoff_reports_on_ground_then_takeoff_then_in_air_as_ardupilot():
    """GCS_MAVLINK_Copter::landed_state: ON_GROUND while land_complete, TAKEOFF while the take-off
    sub-mode climbs (is_taking_off), IN_AIR once it is complete; the vehicle's own controller flies it."""
    v = _armed_in_guided_on_the_ground()
    try:
        assert v.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        v.handle(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 3.0))
        states = []
        for _ in range(800):  # 8 s
            v.step()
            if not states or states[-1][0] != v.landed_state:
                states.append((v.landed_state, v.sim_time_s, v.pos_enu_m[2]))
        seq = [s for s, _, _ in states]
        assert seq == [mav.MAV_LANDED_STATE_ON_GROUND, mav.MAV_LANDED_STATE_TAKEOFF, mav.MAV_LANDED_STATE_IN_AIR]
        t_in_air, z_in_air = states[2][1], states[2][2]
        assert z_in_air == pytest.approx(3.0, abs=0.15) and t_in_air < 4.0  # WPNAV_SPEED_UP 2.5 m/s
        assert v.armed and v.pos_enu_m[2] == pytest.approx(3.0, abs=0.05)  # then it holds there
        assert v.counters["setpoint_accepted"] == 0
    finally:
        v.close()


def test_a_position_target_on_the_ground_keeps_ardupilot_landed_until_it_disarms():
    """What the real ArduCopter SITL did (tests/data/ardupilot-sitl/baseline-no-takeoff): a position
    target in GUIDED switches the sub-mode away from the take-off (set_destination_posvelaccel), and
    that sub-mode only holds the motors at ground idle while landed; after DISARM_DELAY (10 s) on
    the ground ArduPilot disarms."""
    v = _armed_in_guided_on_the_ground()
    try:
        v.handle(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 3.0))
        armed_s = v.armed_at_us * 1e-6
        while v.armed and v.sim_time_s < 15.0:
            v.handle(_position_target_up(v, 3.0))  # asks for 3 m up, every period, from the start
            v.step()
            assert v.pos_enu_m[2] == v.ground_z_enu_m and v.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        assert not v.armed
        assert (v.disarmed_at_us * 1e-6 - armed_s) == pytest.approx(10.0, abs=0.011)
        assert v.counters["setpoint_accepted"] > 900  # accepted, not refused: flown at ground idle
    finally:
        v.close()


def test_once_the_takeoff_is_up_position_targets_fly():
    v = _armed_in_guided_on_the_ground()
    try:
        v.handle(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 3.0))
        while v.landed_state != mav.MAV_LANDED_STATE_IN_AIR:
            v.step()
        for _ in range(300):
            v.handle(_position_target_up(v, 0.005))  # creeping up 0.5 m/s
            v.step()
        assert v.armed and v.pos_enu_m[2] > 3.5
    finally:
        v.close()


def test_tcp_serves_one_client_at_a_time():
    with VehicleThread("ardupilot") as vt:
        first = vt.client
        assert wait_heartbeat(first) is not None
        second = vt.connect_tcp()
        try:
            assert wait_heartbeat(second, 1.5) is None  # queued, not served
            first.close()
            vt.client = None
            assert wait_heartbeat(second, 3.0) is not None
            assert vt.vehicle.server_socket.counters["tcp_clients"] == 2
        finally:
            second.close()


def test_guided_position_target_holds_and_velocity_target_times_out():
    POS_ONLY = 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048
    VEL_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048
    with VehicleThread("ardupilot", spawn="hover", speed_up=6.0) as vt:
        c = vt.client
        wait_heartbeat(c)
        request_all_streams(c, 20)
        set_param(c, "GUID_TIMEOUT", 1.0, mav.MAV_PARAM_TYPE_REAL32)
        c.mav.set_position_target_local_ned_send(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, POS_ONLY, 0.8, 0.0, -0.5, 0, 0, 0, 0, 0, 0, 0, 0
        )
        assert until(lambda: vt.vehicle.counters["setpoint_accepted"] == 1)
        lp = wait_msg(
            c,
            "LOCAL_POSITION_NED",
            5.0,
            lambda m: (
                math.dist((m.x, m.y, m.z), (0.8, 0.0, -0.5)) < 0.05
                and m.time_boot_ms > 2000 + vt.vehicle.last_setpoint_us / 1000
            ),
        )
        assert lp is not None  # reached, and still there past GUID_TIMEOUT: a position target stays in force
        assert vt.vehicle.counters["guided_timeout"] == 0
        c.mav.set_position_target_local_ned_send(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, 0.0, 0.6, 0.0, 0, 0, 0, 0, 0
        )
        lp = wait_msg(c, "LOCAL_POSITION_NED", 2.0, lambda m: m.vy > 0.5)
        assert lp is not None
        assert until(lambda: vt.vehicle.counters["guided_timeout"] == 1, 2.0)
        time.sleep(1.2)
        lp = latest(c, "LOCAL_POSITION_NED")
        assert math.hypot(lp.vx, lp.vy) < 0.05  # stopped and holding
        assert wait_heartbeat(c).custom_mode == CopterMode.GUIDED


def test_a_slow_tcp_client_gets_whole_frames_only():
    """The client stops reading while streams run at 200 Hz: the vehicle queues whole frames
    (and drops whole frames past its backlog), so what the client reads later parses cleanly."""
    import socket as socketlib

    with VehicleThread("ardupilot", speed_up=4.0, connect=False) as vt:
        s = socketlib.socket(socketlib.AF_INET, socketlib.SOCK_STREAM)
        s.setsockopt(socketlib.SOL_SOCKET, socketlib.SO_RCVBUF, 4096)
        s.connect(("127.0.0.1", vt.port))
        try:
            assert until(lambda: vt.vehicle.server_socket.connected)
            # a small kernel send buffer on the vehicle's side, so the backlog shows within a second
            vt.vehicle.server_socket.set_send_buffer_bytes(4096)
            codec = mav.MAVLink(None, 255, 190)
            s.sendall(codec.request_data_stream_encode(1, 1, mav.MAV_DATA_STREAM_ALL, 200, 1).pack(codec))
            time.sleep(1.5)  # not reading
            assert vt.vehicle.server_socket.backlog_bytes > 0
            s.settimeout(0.5)
            parser = mav.MAVLink(None, 255, 190)
            parser.robust_parsing = True
            kinds = Counter()
            t_end = time.monotonic() + 2.0
            while time.monotonic() < t_end:
                try:
                    data = s.recv(65536)
                except TimeoutError:
                    break
                for m in parser.parse_buffer(data) or ():
                    kinds[m.get_type()] += 1
            assert kinds["BAD_DATA"] == 0 and kinds["ATTITUDE"] > 100 and kinds["HEARTBEAT"] >= 1
        finally:
            s.close()


def test_without_gps_fix_guided_refuses_and_guided_nogps_arms():
    with VehicleThread("ardupilot", vehicle_keys={"gps_fix": False}) as vt:
        c = vt.client
        wait_heartbeat(c)
        request_all_streams(c, 10)
        gps = wait_msg(c, "GPS_RAW_INT", 2.0)
        assert gps.fix_type == mav.GPS_FIX_TYPE_NO_FIX and gps.satellites_visible == 0
        ss = wait_msg(c, "SYS_STATUS", 2.0)
        assert ss.onboard_control_sensors_present & mav.MAV_SYS_STATUS_SENSOR_GPS
        assert not ss.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_GPS
        assert wait_msg(c, "GLOBAL_POSITION_INT", 0.5) is None
        assert wait_msg(c, "LOCAL_POSITION_NED", 1.0) is not None  # local position from an external source
        assert set_mode(c, CopterMode.GUIDED).result == mav.MAV_RESULT_FAILED
        assert set_mode(c, CopterMode.GUIDED_NOGPS).result == mav.MAV_RESULT_ACCEPTED
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
