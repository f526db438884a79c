"""The MAVLink link against the simulated vehicle (its own process on loopback): heartbeat and
identification, commands with ACK and retry (serialised per command id, so a lost ACK cannot move
an answer to another request), parameters with echo, signing, the tlog, and the one-line errors of
an endpoint that cannot be opened."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest
from runner_support import FaultProxy

from offboard.link.autopilot import ARDUPILOT, PX4, identify
from offboard.link.commands import CommandResult
from offboard.link.connection import LinkError
from offboard.link.endpoint import parse_endpoint
from offboard.link.link import Link
from offboard.link.mav import mavlink
from offboard.link.params import ParamOutcome
from sim.vehicle_process import SimVehicle, free_port

pytestmark = pytest.mark.timeout(60)
M = mavlink()
KEY = "11" * 16 + "22" * 16


def connected(url, **kw) -> Link:
    link = Link(parse_endpoint(url), **kw)
    link.open(5.0)
    assert link.wait_heartbeat(5.0) is not None
    link.autopilot = identify(link.connection.vehicle)
    return link


@pytest.fixture(scope="module")
def px4(tmp_path_factory):
    with SimVehicle("px4", spawn="ground", lockstep=False) as v:
        yield v


def test_heartbeat_identifies_px4_and_we_send_ours(px4):
    with connected(px4.connect) as link:
        assert link.autopilot is PX4
        assert (link.connection.target_system, link.connection.target_component) == (1, 1)
        assert not link.connection.vehicle.armed
        assert link.connection.counters.sent >= 1  # our own HEARTBEAT went out at once


def test_commands_and_acks(px4):
    with connected(px4.connect) as link:
        a = link.commands.set_message_interval(M.MAVLINK_MSG_ID_ODOMETRY, 100.0)
        b = link.commands.set_message_interval(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0)
        assert a.attempts == 1 and b.attempts == 0  # same id: b waits for a's answer
        c = link.commands.send(M.MAV_CMD_DO_FLIGHTTERMINATION + 1000, (), "UNKNOWN")  # not a command the vehicle knows
        assert c.attempts == 1  # another id: in flight beside a
        assert link.wait_for(lambda: a.done and b.done and c.done, 3.0)
        assert a.accepted and b.accepted and a.attempts == 1 and b.attempts == 1
        assert b.first_sent_s >= a.ack_s
        assert c.result is CommandResult.UNSUPPORTED and c.refused and c.describe() == "UNKNOWN: UNSUPPORTED"
        seen = []
        link.connection.subscribe(lambda m, rx: seen.append(m.get_type()))
        link.wait_for(lambda: seen.count("ODOMETRY") >= 50, 3.0)
        assert seen.count("ODOMETRY") >= 50  # at 100 Hz now (30 Hz by default)


def test_a_lost_ack_is_retried():
    port = free_port()
    with (
        FaultProxy(port) as proxy,
        SimVehicle("px4", spawn="ground", lockstep=False, udp_target_port=proxy.vehicle_side_port),
        connected(f"udpin:127.0.0.1:{port}") as link,
    ):
        proxy.drop_acks = 1
        cmd = link.commands.set_message_interval(M.MAVLINK_MSG_ID_ODOMETRY, 50.0)
        assert link.wait_for(lambda: cmd.done, 3.0)
        assert cmd.accepted and cmd.attempts == 2 and proxy.dropped == 1


def test_a_lost_ack_does_not_move_an_answer_to_another_request_of_the_same_command():
    # two SET_MESSAGE_INTERVAL: one the vehicle accepts, one it refuses (a message it cannot build).
    # The first ACK (the accept) is dropped; matched by send order, the refusal would land on the
    # first request. Serialised, the first is resent and answered, and only then the second goes.
    port = free_port()
    with (
        FaultProxy(port) as proxy,
        SimVehicle("px4", spawn="ground", lockstep=False, udp_target_port=proxy.vehicle_side_port),
        connected(f"udpin:127.0.0.1:{port}") as link,
    ):
        proxy.drop_acks = 1
        odometry = link.commands.set_message_interval(M.MAVLINK_MSG_ID_ODOMETRY, 50.0)
        unknown = link.commands.set_message_interval(M.MAVLINK_MSG_ID_CAMERA_INFORMATION, 5.0)
        assert link.wait_for(lambda: odometry.done and unknown.done, 5.0)
        assert proxy.dropped == 1
        assert odometry.result is CommandResult.ACCEPTED and odometry.attempts == 2
        assert unknown.result is CommandResult.DENIED and unknown.attempts == 1 and unknown.refused
        assert unknown.describe() == f"SET_MESSAGE_INTERVAL({M.MAVLINK_MSG_ID_CAMERA_INFORMATION}): DENIED"
        assert unknown.first_sent_s >= odometry.ack_s


def test_an_unanswered_command_times_out_after_its_attempts():
    # a UDP peer that is not an autopilot: nothing answers
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    link = Link(parse_endpoint(f"udpout:127.0.0.1:{sink.getsockname()[1]}"))
    link.open(1.0)
    link.autopilot = PX4
    cmd = link.commands.send(M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "ARM", retry_s=0.1, max_attempts=3)
    assert link.wait_for(lambda: cmd.done, 2.0)
    assert cmd.result is CommandResult.TIMED_OUT and cmd.timed_out and not cmd.refused and cmd.attempts == 3
    assert cmd.describe() == "ARM: no COMMAND_ACK after 3 attempts"
    received = 0
    sink.settimeout(0.2)
    try:
        while True:
            sink.recv(4096)
            received += 1
    except TimeoutError:
        pass
    assert received >= 3  # heartbeat(s) and three COMMAND_LONGs
    link.close()
    sink.close()


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


def test_a_superseding_command_goes_out_at_once_and_takes_no_ambiguous_answer():
    # a failsafe's command must not wait behind the one it replaces; an ACK that could answer
    # either is credited to neither, and the answer to the resend is the new command's
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(5.0)
    clock = FakeClock()
    link = Link(parse_endpoint(f"udpout:127.0.0.1:{peer.getsockname()[1]}"), clock=clock)
    link.open(1.0)
    link.autopilot = PX4
    arm = link.commands.arm(True)
    waiting = link.commands.arm(False)
    disarm = link.commands.arm(False)
    assert arm.result is CommandResult.SUPERSEDED and arm.describe() == "ARM: superseded"
    assert waiting.result is CommandResult.SUPERSEDED
    assert link.commands.newest(M.MAV_CMD_COMPONENT_ARM_DISARM) is disarm
    assert (arm.attempts, waiting.attempts, disarm.attempts) == (1, 1, 1)  # nothing held back
    vehicle = M.MAVLink(None, srcSystem=1, srcComponent=1)
    ack = M.MAVLink_command_ack_message(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED)
    sent, address = [], None
    while len(sent) < 3:
        data, address = peer.recvfrom(4096)
        sent += [m for m in vehicle.parse_buffer(data) or [] if m.get_type() == "COMMAND_LONG"]
    assert [m.param1 for m in sent] == [1.0, 0.0, 0.0]
    # the vehicle's heartbeat first: only its autopilot's messages are the vehicle's
    heartbeat = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, M.MAV_STATE_STANDBY, 3)
    peer.sendto(heartbeat.pack(vehicle), address)
    assert link.wait_for(lambda: link.connection.vehicle is not None, 2.0)
    link.connection.counters.received = 0

    def answer(at_s: float) -> None:
        clock.t_s = at_s
        peer.sendto(ack.pack(vehicle), address)
        assert link.wait_for(lambda: link.connection.counters.received > 0, 2.0)
        link.connection.counters.received = 0

    answer(disarm.first_sent_s + 0.1)  # inside ARM's retry period: it may be ARM's late answer
    assert not disarm.done
    answer(disarm.ambiguous_until_s + 0.01)
    assert disarm.accepted and disarm.ack_s == pytest.approx(disarm.ambiguous_until_s + 0.01)
    param = link.params.read("MPC_THR_HOVER")
    pending = link.commands.arm(True)
    link.close()
    assert pending.result is CommandResult.LINK_LOST and pending.describe() == "ARM: link lost"
    assert not pending.refused and not pending.timed_out
    assert link.params.settle(param).outcome is ParamOutcome.LINK_LOST
    peer.close()


def test_parameters_read_and_set_with_echo(px4):
    with connected(px4.connect) as link:
        hover = link.param_blocking("MPC_THR_HOVER")
        assert hover.ok and hover.value == pytest.approx(0.4)  # the paper vehicle's true hover: 1.6 kg x 9.8 / 39.2 N
        # an int32 parameter travels bytewise on PX4
        act = link.param_blocking("COM_OBL_RC_ACT", 5, M.MAV_PARAM_TYPE_INT32)
        assert act.ok and act.value == 5.0
        assert link.param_blocking("COM_OBL_RC_ACT").value == 5.0
        link.param_blocking("COM_OBL_RC_ACT", 0, M.MAV_PARAM_TYPE_INT32)
        missing = link.param_blocking("NO_SUCH_PARAM", timeout_s=2.0)
        assert missing.outcome is ParamOutcome.TIMED_OUT and not missing.ok and missing.value is None


def test_ardupilot_over_tcp_sends_only_heartbeats_until_asked():
    with SimVehicle("ardupilot", spawn="ground", lockstep=False) as v, connected(v.connect) as link:
        assert link.autopilot is ARDUPILOT
        link.poll(0.5)
        assert link.telemetry.snapshot() is None
        link.telemetry.set_source(ARDUPILOT.telemetry_source)
        cmds = [link.commands.set_message_interval(m, 50.0) for m in ARDUPILOT.telemetry_messages()]
        assert link.wait_for(lambda: all(c.accepted for c in cmds), 3.0)
        assert link.wait_for(lambda: link.telemetry.snapshot() is not None, 2.0)
        opts = link.param_blocking("GUID_OPTIONS", 8, M.MAV_PARAM_TYPE_INT32)
        assert opts.ok and opts.value == 8.0


def test_signing():
    key = bytes.fromhex(KEY)
    with (
        SimVehicle("px4", spawn="ground", lockstep=False, signing_key_hex=KEY) as v,
        connected(v.connect, signing_key=key) as link,  # the right key: commands answered
    ):
        cmd = link.command_blocking(M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ODOMETRY, 1e4))
        assert cmd.accepted
    with (
        SimVehicle("px4", spawn="ground", lockstep=False, signing_key_hex=KEY) as v,
        connected(v.connect) as link,  # no key: we hear it, it ignores us, and we can say why
    ):
        cmd = link.command_blocking(
            M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ODOMETRY, 1e4), timeout_s=2.0, retry_s=0.3
        )
        assert cmd.timed_out
        assert "--signing-key" in link.connection.signing_hint()
    with SimVehicle("px4", spawn="ground", lockstep=False, signing_key_hex=KEY) as v:
        link = Link(parse_endpoint(v.connect), signing_key=bytes(32))  # a wrong key: nothing verifies
        link.open(2.0)
        assert link.wait_heartbeat(2.0) is None
        assert link.connection.counters.bad_data > 0
        link.close()


def test_tlog_has_both_directions_and_mavlogdump_reads_it(px4, tmp_path):
    tlog = tmp_path / "t.tlog"
    with connected(px4.connect, tlog_path=tlog) as link:
        link.command_blocking(M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ODOMETRY, 2e4))
        link.poll(0.3)
    tool = Path(sys.executable).parent / "mavlogdump.py"  # installed with pymavlink
    out = subprocess.run(
        [sys.executable, str(tool), "--types", "HEARTBEAT,COMMAND_LONG,COMMAND_ACK", str(tlog)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert "COMMAND_LONG" in out.stdout and "COMMAND_ACK" in out.stdout  # ours and the vehicle's
    assert "MAV_AUTOPILOT_PX4" in out.stdout or "autopilot : 12" in out.stdout


def test_tcp_refused_is_one_line():
    port = free_port(socket.SOCK_STREAM)
    link = Link(parse_endpoint(f"tcp:127.0.0.1:{port}"))
    with pytest.raises(LinkError) as err:
        link.open(0.5)
    assert str(err.value).startswith(f"cannot open tcp:127.0.0.1:{port}: connection refused (nothing listening")


def test_udp_port_in_use_is_one_line():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        with pytest.raises(LinkError, match="address already in use"):
            Link(parse_endpoint(f"udpin:127.0.0.1:{port}")).open(0.5)
    finally:
        s.close()
