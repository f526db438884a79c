"""MAVLink 2 signing: with a key, unsigned, wrongly signed and replayed commands and setpoints are
ignored and counted; signed ones work; the vehicle signs what it sends."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.testing import (
    VehicleThread,
    command_ack,
    connect_udp_client,
    set_attitude_target,
    until,
    wait_heartbeat,
    wait_msg,
)

pytestmark = pytest.mark.timeout(60)

KEY = bytes(range(32))
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM


def test_signed_commands_work_and_telemetry_is_signed():
    with VehicleThread("px4", signing_key=KEY, client_key=KEY) as vt:
        c = vt.client
        hb = wait_heartbeat(c)
        assert hb is not None and hb._signed  # the client checked our signature with the same key
        ack = command_ack(c, ARM, 1)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED and ack._signed
        assert vt.vehicle.armed
        ep = vt.vehicle.server_socket.counters
        assert ep["rejected_unsigned"] == ep["rejected_bad_signature"] == ep["rejected_replayed"] == 0
        assert vt.vehicle.ready_line().endswith(", signed")


def test_unsigned_and_wrongly_signed_commands_and_setpoints_are_ignored_and_counted():
    with VehicleThread("px4", signing_key=KEY, client_key=None) as vt:
        c = vt.client  # no key: its frames are unsigned
        assert wait_heartbeat(c) is not None
        assert command_ack(c, ARM, 1, timeout_s=1.0) is None
        set_attitude_target(c, thrust=0.9)
        ep = vt.vehicle.server_socket.counters
        assert until(lambda: ep["rejected_unsigned"] >= 2)
        assert not vt.vehicle.armed and vt.vehicle.counters["setpoint_accepted"] == 0
        wrong, _ = connect_udp_client(0, bytes(32 * [7]))
        for msg in (
            wrong.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0),
            wrong.mav.set_attitude_target_encode(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.9),
        ):
            wrong.port.sendto(msg.pack(wrong.mav), ("127.0.0.1", vt.port))  # signed with another key
        assert until(lambda: ep["rejected_bad_signature"] >= 2)
        wrong.close()
        assert not vt.vehicle.armed and vt.vehicle.counters["setpoint_accepted"] == 0
        assert wait_heartbeat(c) is not None  # still alive and beating


def test_replayed_signed_frame_is_rejected():
    with VehicleThread("px4", signing_key=KEY, client_key=KEY) as vt:
        c = vt.client
        wait_heartbeat(c)
        arm_frame = c.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.mav)
        c.write(arm_frame)
        assert until(lambda: vt.vehicle.armed)
        assert wait_msg(c, "COMMAND_ACK").result == mav.MAV_RESULT_ACCEPTED  # the arm's
        assert command_ack(c, ARM, 0).result == mav.MAV_RESULT_ACCEPTED
        assert not vt.vehicle.armed
        c.write(arm_frame)  # the same signed bytes again: an old timestamp
        ep = vt.vehicle.server_socket.counters
        assert until(lambda: ep["rejected_replayed"] == 1)
        time.sleep(0.1)
        assert not vt.vehicle.armed


def test_signing_over_tcp_for_ardupilot():
    with VehicleThread("ardupilot", signing_key=KEY, client_key=KEY) as vt:
        c = vt.client
        hb = wait_heartbeat(c)
        assert hb._signed
        ack = command_ack(c, mav.MAV_CMD_DO_SET_MODE, 1, 20)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert vt.vehicle.custom_mode == 20
