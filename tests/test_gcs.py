"""A ground station watching (issue 11, item 5): the simulated vehicle's second link, as the SITLs
serve one (PX4: UDP to the GCS port with the normal-mode streams; ArduPilot: a second TCP port,
its own channel and stream rates), and the runner's `--gcs URL` forward with its rule for what the
GCS may send back. Loopback only, free ports; every process is stopped by its PID.

The flights are `offboard sim` processes on a 15 s scenario, with the figures' plotting switched
off to keep the suite's time: the plots are not what is tested.
"""

from __future__ import annotations

import json
import os
import select
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from runner_support import ROOT, write_config

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.link.endpoint import parse_endpoint
from offboard.link.gcs_forward import GcsForward, refusal
from offboard.link.modes import PX4_HOLD, PX4_LAND, PX4_OFFBOARD, CopterMode, Px4AutoSubMode, Px4MainMode
from offboard_cli import main
from sim.gcs_link import PX4_GCS_STREAMS_HZ
from sim.personality_ardupilot import ArduPilotPersonality
from sim.server_socket import SocketSpec, Transport
from sim.testing import CLIENT_COMPID, CLIENT_SYSID, config_with, free_port
from sim.vehicle import Vehicle, VehicleOptions

pytestmark = pytest.mark.timeout(120)
LOOPBACK = "127.0.0.1"
SCENARIO_S = 15.0
_codec = mav.MAVLink(None, CLIENT_SYSID, CLIENT_COMPID)


def _msg(m):
    """A message packed and parsed back, as the forward receives it from a GCS."""
    buf = m.pack(_codec)
    return mav.MAVLink(None).parse_char(buf)


def _command(command: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    return _msg(mav.MAVLink_command_long_message(1, 1, command, 0, *p))


# ---- the forward's rule -----------------------------------------------------------------------------

PX4, AP = mav.MAV_AUTOPILOT_PX4, mav.MAV_AUTOPILOT_ARDUPILOTMEGA
_LAND_MAIN, _LAND_SUB = int(Px4MainMode.AUTO), int(Px4AutoSubMode.LAND)
_OWN = "mode into the runner's"
FENCE = mav.MAV_MISSION_TYPE_FENCE
_DO_SET_MODE = mav.MAV_CMD_DO_SET_MODE


def _set_mode(custom_mode: int):
    return _msg(mav.MAVLink_set_mode_message(1, 1, custom_mode))


_ATTITUDE_SETPOINT = mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5)


@pytest.mark.parametrize(
    "name, msg, autopilot, expected",
    [
        ("gcs heartbeat", _msg(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)), PX4, "heartbeat"),
        ("attitude setpoint", _msg(_ATTITUDE_SETPOINT), PX4, "setpoint"),
        ("sticks", _msg(mav.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0)), PX4, "setpoint"),
        ("data streams", _msg(mav.MAVLink_request_data_stream_message(1, 1, 0, 4, 1)), AP, "stream rate"),
        ("message interval", _command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 250000), PX4, "stream rate"),
        ("param set", _msg(mav.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 5.0, 9)), PX4, "parameter set"),
        ("param set by command", _command(mav.MAV_CMD_DO_SET_PARAMETER, 1, 5.0), AP, "parameter set"),
        ("arm", _command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), PX4, "arm"),
        ("take-off", _command(mav.MAV_CMD_NAV_TAKEOFF), AP, "take-off"),
        ("PX4 into OFFBOARD", _command(_DO_SET_MODE, 1, int(Px4MainMode.OFFBOARD)), PX4, _OWN),
        ("PX4 SET_MODE OFFBOARD", _set_mode(PX4_OFFBOARD), PX4, _OWN),
        ("ArduPilot into GUIDED", _command(_DO_SET_MODE, 1, int(CopterMode.GUIDED)), AP, _OWN),
        ("ArduPilot SET_MODE GUIDED_NOGPS", _set_mode(int(CopterMode.GUIDED_NOGPS)), AP, _OWN),
        ("unknown autopilot into OFFBOARD", _set_mode(PX4_OFFBOARD), None, _OWN),
        (
            "fence upload",
            _msg(mav.MAVLink_mission_count_message(1, 1, 4, mav.MAV_MISSION_TYPE_FENCE)),
            PX4,
            "mission write",
        ),
        # forwarded: the GCS's takeovers and reads
        ("PX4 to Land", _command(_DO_SET_MODE, 1, _LAND_MAIN, _LAND_SUB), PX4, ""),
        ("PX4 SET_MODE Hold", _set_mode(PX4_HOLD), PX4, ""),
        ("ArduPilot to LAND", _command(_DO_SET_MODE, 1, int(CopterMode.LAND)), AP, ""),
        ("ArduPilot SET_MODE BRAKE", _set_mode(int(CopterMode.BRAKE)), AP, ""),
        ("land", _command(mav.MAV_CMD_NAV_LAND), PX4, ""),
        ("return to launch", _command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH), AP, ""),
        ("disarm", _command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0), PX4, ""),
        ("request a message", _command(mav.MAV_CMD_REQUEST_MESSAGE, 148), PX4, ""),
        ("parameter list", _msg(mav.MAVLink_param_request_list_message(1, 1)), AP, ""),
        ("parameter read", _msg(mav.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1)), PX4, ""),
        ("mission download", _msg(mav.MAVLink_mission_request_list_message(1, 1, 0)), PX4, ""),
    ],
)
def test_what_a_gcs_may_send_to_the_vehicle_through_the_runner(name, msg, autopilot, expected):
    assert msg is not None, name
    assert refusal(msg, autopilot) == expected, name


def test_ardupilot_mode_numbers_are_not_read_as_px4_ones():
    """ArduPilot LAND is 9, whose PX4 reading would be main mode 0: only the vehicle's own
    autopilot's meaning counts once its heartbeat is known (and PX4 Land is never GUIDED)."""
    assert refusal(_command(mav.MAV_CMD_DO_SET_MODE, 1, int(CopterMode.LAND)), AP) == ""
    assert refusal(_msg(mav.MAVLink_set_mode_message(1, 1, PX4_LAND)), PX4) == ""
    assert refusal(_msg(mav.MAVLink_set_mode_message(1, 1, int(CopterMode.GUIDED))), PX4) == ""


def test_nothing_from_the_gcs_reaches_a_signed_vehicle():
    for msg in (_msg(mav.MAVLink_param_request_list_message(1, 1)), _command(mav.MAV_CMD_NAV_LAND)):
        assert refusal(msg, PX4, signed=True) == "signed link"


# ---- the forward never waits for its GCS -----------------------------------------------------------


def _frame(i: int) -> bytes:
    return mav.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav.MAVLink(None, 1, 1))


# The runner's side is a deque append; its worst single call still includes the host's stalls and
# the GIL's switch interval (5 ms) while the forward's thread runs Python: far below a TCP connect's
# timeout or a full socket's wait, which is what these bounds are to catch.
WORST_CALL_S = 0.05


def _push(forward: GcsForward, n: int) -> float:
    """Seconds the runner's side takes to hand n frames to the forward (its worst single call)."""
    worst = 0.0
    frame = _frame(0)
    for _ in range(n):
        t0 = time.perf_counter()
        forward.from_vehicle(frame)
        worst = max(worst, time.perf_counter() - t0)
    return worst


def test_an_unreachable_gcs_never_holds_the_runner():
    port = free_port(socket.SOCK_STREAM)  # nothing listens there: connection refused
    forward = GcsForward(parse_endpoint(f"tcp:{LOOPBACK}:{port}"), reopen_s=0.1).start()
    try:
        t0 = time.perf_counter()
        worst = _push(forward, 20000)
        assert time.perf_counter() - t0 < 0.5
        time.sleep(0.4)
        assert forward.counters["open_failed"] >= 2  # and it keeps trying
        notes = forward.take_notes()
        assert len(notes) == 1 and "cannot open it" in notes[0], notes
    finally:
        t0 = time.perf_counter()
        forward.close()
        assert time.perf_counter() - t0 < 1.5
    assert worst < WORST_CALL_S, worst


def test_a_gcs_that_stops_reading_loses_frames_not_the_runners_time():
    """A TCP GCS that accepts and never reads: the kernel's buffers fill, the forward's backlog
    fills, whole frames are dropped and counted; the runner's side never waits."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind((LOOPBACK, 0))
    server.listen(1)
    forward = GcsForward(parse_endpoint(f"tcp:{LOOPBACK}:{server.getsockname()[1]}"), queue_messages=5000).start()
    try:
        conn, _ = server.accept()
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        worst = 0.0
        for _ in range(60):  # 60 x 5000 frames of 39 bytes: ~12 MB, far beyond every buffer
            worst = max(worst, _push(forward, 5000))
            time.sleep(0.005)
        time.sleep(0.3)
        c = forward.counters
        assert c["dropped_slow_gcs"] + c["dropped_queue_full"] > 0, c
        assert worst < WORST_CALL_S, worst
        # and what did arrive are whole frames: the GCS's parser finds no broken one
        conn.setblocking(False)
        parser, good, bad = mav.MAVLink(None), 0, 0
        parser.robust_parsing = True
        try:
            for _ in range(200):
                data = conn.recv(65536)
                for m in parser.parse_buffer(data) or ():
                    bad, good = bad + (m.get_type() == "BAD_DATA"), good + (m.get_type() == "ATTITUDE")
        except BlockingIOError:
            pass
        assert good > 0 and bad == 0, (good, bad)
        conn.close()
    finally:
        forward.close()
        server.close()


def test_a_gcs_that_floods_gets_a_bounded_share_of_each_poll():
    """5000 messages from the GCS in 0.1 s: the runner takes at most FROM_GCS_PER_POLL per poll,
    the thread keeps at most FROM_GCS_MESSAGES waiting and counts the rest as dropped."""
    from offboard.link.gcs_forward import FROM_GCS_MESSAGES, FROM_GCS_PER_POLL

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind((LOOPBACK, 0))
    forward = GcsForward(parse_endpoint(f"udpout:{LOOPBACK}:{gcs.getsockname()[1]}")).start()
    try:
        forward.from_vehicle(_frame(0))  # the GCS learns the forward's address from it
        gcs.settimeout(5.0)
        _data, forward_addr = gcs.recvfrom(65535)
        request = mav.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1).pack(_codec)
        for _ in range(50):
            gcs.sendto(request * 100, forward_addr)  # 100 frames a datagram
            time.sleep(0.002)
        end = time.monotonic() + 1.0
        while forward.counters["from_gcs"] < 5000 and time.monotonic() < end:
            time.sleep(0.02)
        taken = forward.take_from_gcs()
        assert len(taken) == FROM_GCS_PER_POLL and all(m.get_type() == "PARAM_REQUEST_READ" for m in taken)
        c = forward.counters  # (a datagram the kernel dropped under load is not the forward's)
        assert c["from_gcs"] >= 4000 and c["dropped_from_gcs"] == c["from_gcs"] - FROM_GCS_MESSAGES, c
    finally:
        forward.close()
        gcs.close()


# ---- the vehicle's second link: its own channel ----------------------------------------------------


class _Served:
    """A vehicle in a thread with a GCS link (loopback, free ports)."""

    def __init__(self, personality: str, offboard: SocketSpec, gcs: SocketSpec):
        opts = VehicleOptions(personality=personality, spawn="hover", server_socket=offboard, gcs_socket=gcs)
        self.vehicle = Vehicle(config_with(), opts)

    def __enter__(self):
        self.vehicle.start()
        self.thread = threading.Thread(target=self.vehicle.serve, daemon=True)
        self.thread.start()
        return self.vehicle

    def __exit__(self, *exc):
        self.vehicle.stop()
        self.thread.join(5.0)
        self.vehicle.close()


def _collect(conn, seconds: float) -> Counter:
    seen: Counter = Counter()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None:
            seen[m.get_type()] += 1
    return seen


def _tcp_client(port: int):
    return mavutil.mavlink_connection(
        f"tcp:{LOOPBACK}:{port}", source_system=CLIENT_SYSID, source_component=CLIENT_COMPID, retries=20
    )


def test_ardupilot_second_port_is_its_own_channel_with_its_own_stream_rates():
    """The GCS asks for every stream at 4 Hz on its port: it gets them, the offboard port keeps
    its own (only HEARTBEAT until its client asks); answers go to the port that asked, STATUSTEXT
    to both."""
    offboard = SocketSpec(Transport.TCP, (LOOPBACK, 0))
    gcs_port = free_port(socket.SOCK_STREAM)
    with _Served("ardupilot", offboard, SocketSpec(Transport.TCP, (LOOPBACK, gcs_port))) as v:
        assert v.gcs is not None and v.gcs.served
        runner, gcs = _tcp_client(v.server_socket.bound[1]), _tcp_client(gcs_port)
        try:
            assert runner.wait_heartbeat(timeout=5) and gcs.wait_heartbeat(timeout=5)  # both ports' clients accepted
            gcs.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_ALL, 4, 1)
            gcs.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)  # HOME_POSITION
            disarm = mav.MAV_CMD_COMPONENT_ARM_DISARM
            gcs.mav.command_long_send(1, 1, disarm, 0, 0, 0, 0, 0, 0, 0, 0)  # in the air: refused, with a text
            seen_gcs, seen_runner = _collect(gcs, 1.0), _collect(runner, 0.2)
        finally:
            runner.close()
            gcs.close()
    assert 3 <= seen_gcs["LOCAL_POSITION_NED"] <= 6 and 3 <= seen_gcs["ATTITUDE"] <= 6, seen_gcs  # 4 Hz x 1 s
    assert seen_gcs["COMMAND_ACK"] == 2 and seen_gcs["HOME_POSITION"] >= 1, seen_gcs
    assert seen_gcs["STATUSTEXT"] >= 1 and seen_runner["STATUSTEXT"] >= 1  # the refusal's text: both ports
    assert set(seen_runner) <= {"HEARTBEAT", "STATUSTEXT"}, seen_runner  # no streams, no ACKs on the runner's


def test_px4_gcs_link_streams_the_normal_mode_set_and_answers_on_itself():
    """PX4: the GCS link sends to the GCS's port with PX4's normal-mode rates (ATTITUDE 15 Hz, not
    the offboard link's 100); a SET_MESSAGE_INTERVAL there changes that link only."""
    runner = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:0", source_system=245, source_component=191)
    gcs = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:0", source_system=CLIENT_SYSID, source_component=CLIENT_COMPID)
    offboard = SocketSpec(Transport.UDP, (LOOPBACK, 0), (LOOPBACK, runner.port.getsockname()[1]))
    gcs_spec = SocketSpec(Transport.UDP, (LOOPBACK, 0), (LOOPBACK, gcs.port.getsockname()[1]))
    try:
        with _Served("px4", offboard, gcs_spec) as v:
            assert v.gcs is not None and v.gcs.served
            seen = _collect(gcs, 1.2)
            assert 14 <= seen["ATTITUDE"] <= 22 and 4 <= seen["GLOBAL_POSITION_INT"] <= 8, seen  # 15 and 5 Hz
            assert "ODOMETRY" not in seen and seen["HEARTBEAT"] >= 1
            assert set(seen) <= {mav.mavlink_map[mid].msgname for mid in PX4_GCS_STREAMS_HZ}, seen
            gcs.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, -1, 0, 0, 0, 0, 0)  # ATTITUDE off
            gcs.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
            seen_gcs, seen_runner = _collect(gcs, 0.6), _collect(runner, 0.3)
    finally:
        runner.close()
        gcs.close()
    assert seen_gcs["COMMAND_ACK"] == 1 and seen_gcs["PARAM_VALUE"] == 1, seen_gcs
    assert seen_gcs["ATTITUDE"] <= 1 and seen_gcs["GLOBAL_POSITION_INT"] >= 2, seen_gcs
    assert seen_runner["ATTITUDE"] >= 15 and "PARAM_VALUE" not in seen_runner and "COMMAND_ACK" not in seen_runner


# ---- during an `offboard sim` flight ---------------------------------------------------------------


# `offboard sim` as a process of its own, as a user runs it (the runner must not share this test's
# interpreter, whose GCS threads would stall it), with a stand-in for the figures' module: they are
# not what is tested, and matplotlib's import and drawing are most of a short flight's time
OFFBOARD_WITHOUT_PLOTS = (
    "import sys, types; "
    "sys.modules['offboard.records.plots'] = types.SimpleNamespace(write_plots=lambda *a, **k: []); "
    "from offboard_cli import main; sys.exit(main(sys.argv[1:]))"
)


@pytest.fixture
def sim(tmp_path):
    """`offboard sim` on a 15 s scenario, plots off; returns its summary."""
    cfg = write_config(tmp_path / "short.toml", scenario={"duration_s": SCENARIO_S})
    runs = iter(range(100))

    def run(*args: str) -> dict:
        n = next(runs)
        out = tmp_path / f"run{n}.json"
        argv = ["sim", "--config", str(cfg), "--quiet", "--log-dir", str(tmp_path / f"run{n}"), "--json", str(out)]
        proc = subprocess.run(
            [sys.executable, "-c", OFFBOARD_WITHOUT_PLOTS, *argv, *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=110,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        doc = json.loads(out.read_text())
        assert doc["outcome"] == "completed", doc.get("reason")
        return doc

    return run


class Watcher(threading.Thread):
    """A pymavlink GCS on the vehicle's second link: what it sees while the vehicle is armed in
    OFFBOARD, and one parameter read during the flight."""

    def __init__(self, url: str, param: bytes, flying_modes: set[int]):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(url, source_system=CLIENT_SYSID, source_component=CLIENT_COMPID)
        self.param, self.flying_modes = param, flying_modes
        self.flying = False
        self.seen_flying: Counter = Counter()
        self.boot_ms: list[int] = []  # time_boot_ms of ATTITUDE while flying
        self.param_value = None
        self.done = threading.Event()

    def run(self) -> None:
        asked = False
        while not self.done.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            kind = m.get_type()
            if kind == "HEARTBEAT" and m.get_srcSystem() == 1:
                self.flying = m.custom_mode in self.flying_modes and bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
                if self.flying and not asked:
                    self.conn.mav.param_request_read_send(1, 1, self.param, -1)
                    asked = True
            if kind == "PARAM_VALUE" and m.param_id == self.param.decode():
                self.param_value = m.param_value
            if self.flying:
                self.seen_flying[kind] += 1
                if kind == "ATTITUDE":
                    self.boot_ms.append(m.time_boot_ms)

    def stop(self) -> None:
        self.done.set()
        self.join(5.0)
        self.conn.close()


class Listener(threading.Thread):
    """A GCS at the runner's --gcs udpout address: counts the vehicle's messages, sends a heartbeat,
    a setpoint (to be refused) and a parameter request (to be forwarded), then goes away."""

    def __init__(self, port: int, leave_after: int):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, port))
        self.leave_after = leave_after
        self.seen: Counter = Counter()
        self.left = threading.Event()

    def run(self) -> None:
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        codec = mav.MAVLink(None, CLIENT_SYSID, CLIENT_COMPID)
        sent = False
        while sum(self.seen.values()) < self.leave_after:
            if not select.select([self.sock], [], [], 5.0)[0]:
                break
            data, runner_addr = self.sock.recvfrom(65535)
            for m in parser.parse_buffer(data) or ():
                self.seen[m.get_type()] += 1
            if not sent and self.seen["HEARTBEAT"]:
                for out in (
                    mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
                    mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.0),
                    mav.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1),
                ):
                    self.sock.sendto(out.pack(codec), runner_addr)
                sent = True
        self.sock.close()  # the GCS goes away in the middle of the flight
        self.left.set()


def _assert_close(ma: dict, mb: dict, tol_m: float) -> None:
    """Table 2 per-axis figures within tol_m, as magnitudes: the largest error of a window may take
    either sign at the same size (a flight that starts 10 ms later in the disturbance's phase)."""
    assert not ma["bound_violation"] and not mb["bound_violation"]
    for key in ("steady_state_error_m", "max_abs_position_m"):
        for axis in range(3):
            assert abs(abs(ma[key][axis]) - abs(mb[key][axis])) < tol_m, (key, axis, ma[key], mb[key])
    assert abs(ma["rms_position_error_m"] - mb["rms_position_error_m"]) < tol_m


def _assert_same_flight(a: dict, b: dict) -> None:
    """Two lockstep flights of the same scenario agree within the start-up race's spread (README,
    the main job: a flight starts after 1 or 2 s of the vehicle's own hold; over this scenario's 5 s
    of steady state two unwatched flights that started so measured RMS 0.038 / 0.055 mm, max |x|
    2000.007 / 1999.980 mm, y's largest error -0.076 / +0.069 mm); a GCS that fought the runner (a
    second controller's setpoints, or its telemetry cut to a GCS's 4 Hz) would move them by far
    more, or end the flight in a failsafe."""
    _assert_close(a["metrics"], b["metrics"], 5e-5)
    assert a["scenario_cycles"] == b["scenario_cycles"]


def test_a_ground_station_watches_an_offboard_sim_flight_on_both_paths(sim):
    """PX4: a pymavlink GCS on the vehicle's second link sees heartbeats, position and attitude at
    the GCS rates during the flight and reads a parameter; the runner's --gcs forward delivers
    the vehicle's telemetry to a UDP listener, refuses its heartbeat and setpoint, forwards its
    parameter request; the listener then goes away mid-flight; the flight is the same as one
    with nobody watching."""
    gcs_port, forward_port = free_port(), free_port()
    watcher = Watcher(f"udpin:{LOOPBACK}:{gcs_port}", b"COM_OF_LOSS_T", {PX4_OFFBOARD})
    listener = Listener(forward_port, leave_after=3000)
    watcher.start()
    listener.start()
    try:
        watched = sim("--vehicle-gcs-port", str(gcs_port), "--gcs", f"udpout:{LOOPBACK}:{forward_port}")
    finally:
        watcher.stop()
        listener.join(5.0)
    plain = sim()
    # the vehicle's second link, during the flight
    seen = watcher.seen_flying
    assert seen["HEARTBEAT"] >= 5 and seen["GLOBAL_POSITION_INT"] >= 40 and seen["LOCAL_POSITION_NED"] >= 5, seen
    span_s = (watcher.boot_ms[-1] - watcher.boot_ms[0]) / 1000.0
    assert span_s >= SCENARIO_S - 2, span_s  # it watched the whole flight
    assert 12.0 <= len(watcher.boot_ms) / span_s <= 18.0  # PX4 normal mode's 15 Hz, not the offboard 100 Hz
    assert watcher.param_value == pytest.approx(1.0)  # COM_OF_LOSS_T, read over the second link
    # the runner's forward
    assert listener.left.is_set() and listener.seen["ODOMETRY"] >= 500 and listener.seen["HEARTBEAT"] >= 1
    g = watched["gcs"]
    assert g["to_gcs"] > listener.seen["ODOMETRY"] and g["errors"] == 0
    assert g["refused"] == {"heartbeat": 1, "setpoint": 1} and g["to_vehicle"] == 1, g
    assert watched["vehicle"]["gcs_connect"] == f"udpin:{LOOPBACK}:{gcs_port}"
    _assert_same_flight(watched, plain)


GCS_STREAM_HZ = 5  # MAVProxy's stream rate in the test (its default is 4)


def _mavproxy_class():
    from test_vehicle_mavproxy import MAVPROXY, MavProxy

    return MAVPROXY, MavProxy


@pytest.mark.slow  # MAVProxy's start and a real-time flight: ~25 s
@pytest.mark.timeout(200)
def test_mavproxy_on_the_ardupilot_second_port_during_an_offboard_sim_flight(tmp_path):
    """MAVProxy on SERIAL2's port while the runner flies on SERIAL0's: it downloads the parameters
    and asks for its streams at 5 Hz (REQUEST_DATA_STREAM) on its own channel, and watches the
    flight; the runner's telemetry keeps its own rates (at 5 Hz its stale-telemetry failsafe would
    end the flight) and the flight its figures. Real time, so that MAVProxy, which takes a second
    or two to connect and ask, watches most of the flight on a host of any speed."""
    path, MavProxy = _mavproxy_class()
    if path is None:
        pytest.skip("MAVProxy not installed (pip install -e '.[interop]')")
    port = free_port(socket.SOCK_STREAM)
    state = tmp_path / "mavproxy"
    state.mkdir()
    cfg = write_config(tmp_path / "short.toml", scenario={"duration_s": SCENARIO_S})
    args = ["sim", "--realtime", "--personality", "ardupilot", "--config", str(cfg), "--json", "ap.json"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "offboard_cli", *args, "--vehicle-gcs-port", str(port)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    mp = None
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert "vehicle ready" in line, line
        mp = MavProxy(f"tcp:{LOOPBACK}:{port}", state)
        assert mp.wait_for("online system 1", 20.0), "".join(mp.lines)
        # MAVProxy sends REQUEST_DATA_STREAM every 15 s and when its rate setting changes (its first,
        # at its start, went unanswered here): a new rate asks for it now, on its own channel
        mp.send(f"set streamrate {GCS_STREAM_HZ}")
        _out, err = proc.communicate(timeout=150)
        assert proc.returncode == 0, err[-2000:]
        n = len(ArduPilotPersonality().param_specs(1, 0.4))
        assert mp.wait_for(f"Received {n} parameters", 10.0), "".join(mp.lines)
    finally:
        if mp is not None:
            mp.stop()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    doc = json.loads((tmp_path / "ap.json").read_text())
    assert doc["autopilot"] == "ArduPilot" and doc["outcome"] == "completed" and doc["pacing"] == "realtime"
    _assert_close(doc["metrics"], doc["in_process"], 2e-4)  # real time: 0.02 to 0.04 mm measured
    # MAVProxy's own log: what it saw of the flight, at the rate it asked for on its channel
    boot_ms = _flying_position_times(state / "mav.tlog", {int(CopterMode.GUIDED), int(CopterMode.GUIDED_NOGPS)})
    assert len(boot_ms) >= 2, "".join(mp.lines)
    span_s = (boot_ms[-1] - boot_ms[0]) / 1000.0
    assert span_s >= SCENARIO_S - 5, span_s
    assert GCS_STREAM_HZ - 1 <= len(boot_ms) / span_s <= GCS_STREAM_HZ + 1, (len(boot_ms), span_s)


def _flying_position_times(tlog: Path, flying_modes: set[int]) -> list[int]:
    """time_boot_ms of the LOCAL_POSITION_NED a tlog holds while the vehicle was armed in a mode of
    flying_modes."""
    log = mavutil.mavlink_connection(str(tlog))
    flying, out = False, []
    while (m := log.recv_match()) is not None:
        if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
            flying = m.custom_mode in flying_modes and bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        elif m.get_type() == "LOCAL_POSITION_NED" and flying:
            out.append(m.time_boot_ms)
    log.close()
    return out


# ---- the command line --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, words",
    [
        (["fly", "--connect", "udpin:127.0.0.1:14540", "--gcs", "nonsense"], "--gcs: "),
        (["sim", "--gcs", "udpin:[::1]:14550"], "--gcs: "),
        (["sim", "--vehicle-gcs-port", "70000"], "--vehicle-gcs-port must be 0..65535, got 70000"),
        (["vehicle", "--personality", "px4", "--gcs-port", "0"], "--gcs-port must be 1..65535, got 0"),
        (["vehicle", "--personality", "px4", "--no-gcs", "--gcs-port", "14550"], "--no-gcs cannot be given with"),
        (
            ["vehicle", "--personality", "ardupilot", "--gcs-bind", "127.0.0.1:1"],
            "--gcs-bind is for the px4 personality",
        ),
        (["vehicle", "--personality", "px4", "--gcs-bind", "nowhere"], "--gcs-bind: expected HOST:PORT"),
    ],
)
def test_bad_gcs_arguments_are_one_line_and_exit_2(argv, words, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be flown or written: the check comes first
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and "Traceback" not in err[0], err
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow  # one more flight: the fast tests cover the forward to an unreachable address
def test_a_flight_forwarded_to_an_unreachable_gcs_is_flown_as_without_one(sim):
    port = free_port(socket.SOCK_STREAM)  # refused: nothing listens there
    doc = sim("--gcs", f"tcp:{LOOPBACK}:{port}")
    g = doc["gcs"]
    assert g["open_failed"] >= 1 and g["to_gcs"] == 0 and g["errors"] == 0, g
    _assert_close(doc["metrics"], doc["in_process"], 1e-4)


class TakeoverGcs(threading.Thread):
    """A GCS at the runner's --gcs address that, once it has seen the vehicle fly in OFFBOARD for a
    while, switches it to Land (SET_MODE, as QGroundControl's mode menu sends it)."""

    def __init__(self, port: int, after_offboard_heartbeats: int = 3):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, port))
        self.after = after_offboard_heartbeats
        self.sent = threading.Event()

    def run(self) -> None:
        parser, codec = mav.MAVLink(None), mav.MAVLink(None, CLIENT_SYSID, CLIENT_COMPID)
        parser.robust_parsing = True
        seen = 0
        while not self.sent.is_set() and select.select([self.sock], [], [], 10.0)[0]:
            data, runner_addr = self.sock.recvfrom(65535)
            for m in parser.parse_buffer(data) or ():
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.custom_mode == PX4_OFFBOARD:
                    seen += 1
            if seen >= self.after:
                land = mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_LAND)
                self.sock.sendto(land.pack(codec), runner_addr)
                self.sent.set()
        self.sock.close()


@pytest.mark.slow  # a flight that a GCS ends: the takeover path of the rule, end to end
def test_a_gcs_takes_the_vehicle_back_through_the_runners_forward(tmp_path):
    """The forward passes a mode change to Land (a takeover); the vehicle lands; the runner sees it
    leave OFFBOARD, stops streaming and commands nothing (docs/runner.md, Failsafes): exit 5."""
    port = free_port()
    gcs = TakeoverGcs(port)
    gcs.start()
    cfg = write_config(tmp_path / "short.toml", scenario={"duration_s": SCENARIO_S})
    argv = ["sim", "--config", str(cfg), "--quiet", "--json", str(tmp_path / "out.json"), "--log-dir", str(tmp_path)]
    proc = subprocess.run(
        [sys.executable, "-c", OFFBOARD_WITHOUT_PLOTS, *argv, "--gcs", f"udpout:{LOOPBACK}:{port}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=110,
    )
    gcs.join(5.0)
    assert gcs.sent.is_set()
    assert proc.returncode == 5, proc.stderr[-2000:]
    assert "vehicle switched to AUTO.LAND" in proc.stderr.strip().splitlines()[-1]
    doc = json.loads((tmp_path / "out.json").read_text())
    assert doc["gcs"]["to_vehicle"] == 1 and doc["gcs"]["refused"] == {}, doc["gcs"]
    f = doc["failsafe"]
    assert f["fault"] == "left_offboard" and f["phase"] == "scenario" and f["action"] == "stopped streaming", f
