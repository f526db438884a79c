"""Hostile or confused peers (issue 9, item 4). Loopback only, free ports; every vehicle runs in a
thread of this process or in its own process stopped by its PID (sim.vehicle_process).

- a command with a non-finite or absurd parameter is DENIED (NAV_TAKEOFF to 1e30 m climbed without
  limit);
- a local client streaming frames at the vehicle does not take its telemetry from the target;
- the link pins the vehicle's UDP address: a heartbeat with its system id from elsewhere is ignored;
- an older telemetry frame never overwrites a newer one, and a flight through a proxy that swaps
  adjacent telemetry datagrams tracks as well as one through a proxy that does not;
- signed frames captured from one run of the vehicle are refused by the next, with the same key.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from runner_support import LOOPBACK, MSG_ODOMETRY, frames_of, wait_until

from offboard.config import loading as config
from offboard.link.connection import Connection
from offboard.link.endpoint import parse_endpoint
from offboard.link.telemetry import CLOCK_RESTART_S, Telemetry
from sim import signing_state
from sim.personality import MAX_TAKEOFF_HEIGHT_M
from sim.personality_px4 import PX4_HOLD, PX4_TAKEOFF
from sim.server_socket import SocketSpec, Transport
from sim.testing import VehicleThread, command_ack, command_long, free_port, until, wait_heartbeat
from sim.vehicle import Vehicle, VehicleOptions

pytestmark = pytest.mark.timeout(120)

ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF
KEY = bytes(range(32))


def takeoff_ack(c, alt_amsl_m: float):
    """(COMMAND_ACK or None, the STATUSTEXTs sent before it: a refusal says why first)."""
    command_long(c, TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt_amsl_m)
    texts = []
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        m = c.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.1)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(m)
        elif m.command == TAKEOFF:
            return m, texts
    return None, texts


# ---- command parameters ------------------------------------------------------------------------


def test_takeoff_to_an_infinite_or_absurd_altitude_is_denied_and_the_vehicle_stays_put():
    with VehicleThread("px4") as vt:
        c, v = vt.client, vt.vehicle
        wait_heartbeat(c)
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        home_alt_m = v.home.alt_m
        for alt in (1e30, math.inf, -math.inf, home_alt_m + MAX_TAKEOFF_HEIGHT_M + 1.0):
            ack, texts = takeoff_ack(c, alt)
            assert ack is not None and ack.result == mav.MAV_RESULT_DENIED, alt
            said = [t for t in texts if "Takeoff denied" in t.text]
            assert said and said[0].severity == mav.MAV_SEVERITY_CRITICAL
        assert v.custom_mode != PX4_TAKEOFF and v.landed and v.pos_enu_m[2] < 0.05
        assert v.armed  # a refused command changes nothing
        # just inside the limit is a take-off to that height (PX4 accepts any finite height)
        assert takeoff_ack(c, home_alt_m + 50.0)[0].result == mav.MAV_RESULT_ACCEPTED
        assert v.custom_mode == PX4_TAKEOFF and abs(v.takeoff_z_enu_m - (-v.home.pos_ned_m[2] + 50.0)) < 1e-6


def test_takeoff_below_the_minimum_is_raised_to_mis_takeoff_alt_as_px4_does():
    with VehicleThread("px4", speed_up=8.0) as vt:
        c, v = vt.client, vt.vehicle
        wait_heartbeat(c)
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        ack, texts = takeoff_ack(c, v.home.alt_m + 0.5)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert any("Using minimum takeoff altitude: 2.50 m" in t.text for t in texts)
        home_z_enu_m = -v.home.pos_ned_m[2]
        assert abs(v.takeoff_z_enu_m - (home_z_enu_m + 2.5)) < 1e-6
        assert until(lambda: v.custom_mode == PX4_HOLD, 8.0)
        assert abs(v.pos_enu_m[2] - (home_z_enu_m + 2.5)) < 0.2


def test_ardupilot_takeoff_to_an_infinite_or_absurd_height_fails():
    from offboard.link.modes import CopterMode

    with VehicleThread("ardupilot") as vt:
        c, v = vt.client, vt.vehicle
        wait_heartbeat(c)
        ack = command_ack(c, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CopterMode.GUIDED)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        assert command_ack(c, ARM, 1).result == mav.MAV_RESULT_ACCEPTED
        for height_m in (1e30, math.inf, math.nan, MAX_TAKEOFF_HEIGHT_M + 1.0):
            ack = command_ack(c, TAKEOFF, 0, 0, 0, 0, 0, 0, height_m)
            assert ack.result == mav.MAV_RESULT_FAILED, height_m
        assert v.landed and v.pos_enu_m[2] < 0.05
        assert command_ack(c, TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0).result == mav.MAV_RESULT_ACCEPTED


# ---- the vehicle's telemetry goes to its target ------------------------------------------------


def test_a_client_streaming_frames_does_not_starve_the_configured_target():
    with VehicleThread("px4") as vt:
        c = vt.client  # listening at the vehicle's target port
        wait_heartbeat(c)
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.bind((LOOPBACK, 0))
        other.setblocking(False)
        codec = mav.MAVLink(None, 200, mav.MAV_COMP_ID_ONBOARD_COMPUTER)
        hb = codec.heartbeat_encode(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        stop = threading.Event()

        def stream():  # a valid frame every 2 ms: before, every reply went to its sender
            while not stop.is_set():
                other.sendto(hb.pack(codec), (LOOPBACK, vt.port))
                time.sleep(0.002)

        t = threading.Thread(target=stream, daemon=True)
        t.start()
        try:
            time.sleep(0.2)
            while c.recv_match(blocking=False) is not None:
                pass
            t0, n_att = time.monotonic(), 0
            while time.monotonic() - t0 < 1.0:
                m = c.recv_match(type="ATTITUDE", blocking=True, timeout=0.1)
                n_att += m is not None
        finally:
            stop.set()
            t.join(1.0)
        got_other = 0
        while True:
            try:
                got_other += len(other.recv(65536)) > 0
            except BlockingIOError:
                break
        other.close()
        assert vt.vehicle.counters["rx:HEARTBEAT"] > 100  # the stream reached the vehicle
        assert n_att >= 80  # ATTITUDE at 100 Hz still reaches the target (~100 in the second)
        assert got_other > 0  # and the other client is answered too


# ---- the link pins the vehicle's address -------------------------------------------------------


def _px4_heartbeat(codec, custom_mode: int) -> bytes:
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED
    msg = codec.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, custom_mode, 4)
    return msg.pack(codec)


def test_the_link_ignores_a_heartbeat_with_the_vehicles_sysid_from_another_address():
    port = free_port()
    link = Connection(parse_endpoint(f"udpin:{LOOPBACK}:{port}"))
    link.open()
    notes: list[str] = []
    link.on_note = notes.append
    cfg = config.load()
    spec = SocketSpec(Transport.UDP, (LOOPBACK, 0), (LOOPBACK, port))
    vehicle = Vehicle(cfg, VehicleOptions(server_socket=spec)).start()
    th = threading.Thread(target=vehicle.serve, daemon=True)
    th.start()
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind((LOOPBACK, 0))
    spoof.setblocking(False)
    codec = mav.MAVLink(None, 1, 1)  # the vehicle's own system and component id
    try:
        assert wait_until(lambda: link.receive(0.05) >= 0 and link.vehicle is not None, 5.0)
        assert link.vehicle_address == vehicle.server_socket.bound
        real_mode = link.vehicle.custom_mode
        fake_mode = real_mode ^ (1 << 16)
        for _ in range(20):
            spoof.sendto(_px4_heartbeat(codec, fake_mode), (LOOPBACK, port))
            link.receive(0.01)
        assert link.counters.foreign_source_dropped >= 20
        assert link.vehicle.custom_mode == real_mode
        assert len(notes) == 1 and f"{spoof.getsockname()[1]}" in notes[0] and "pinned" in notes[0]
        link.send_heartbeat_if_due(time.monotonic() + 10.0)  # our own traffic goes to the vehicle only
        time.sleep(0.05)
        assert select.select([spoof], [], [], 0.0)[0] == []
        # the vehicle goes quiet; a spoofer's heartbeats must not keep the link looking alive
        vehicle.loop.stop()
        th.join(2.0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            spoof.sendto(_px4_heartbeat(codec, real_mode), (LOOPBACK, port))
            link.receive(0.02)
        assert link.heartbeat_age_s() > 1.2
    finally:
        vehicle.loop.stop()
        th.join(2.0)
        vehicle.close()
        spoof.close()
        link.close()


# ---- older telemetry never overwrites newer ---------------------------------------------------


def _odometry(t_usec: int, x_m: float):
    return mav.MAVLink_odometry_message(
        t_usec,
        mav.MAV_FRAME_LOCAL_NED,
        mav.MAV_FRAME_BODY_FRD,
        x_m,
        0,
        -1,
        [1, 0, 0, 0],
        0,
        0,
        0,
        0,
        0,
        0,
        [math.nan] * 21,
        [math.nan] * 21,
    )


def test_an_older_telemetry_sample_is_dropped_by_the_vehicles_timestamp():
    tel = Telemetry()
    assert tel.handle(_odometry(2_000_000, 2.0), 0.0)
    assert not tel.handle(_odometry(1_990_000, 1.0), 0.001)  # one period late: dropped
    assert not tel.handle(_odometry(2_000_000, 3.0), 0.002)  # the same timestamp again: dropped
    assert tel.snapshot().pos_enu_m[1] == 2.0 and tel.stale == 2
    assert tel.handle(_odometry(2_010_000, 4.0), 0.01)
    # a jump back further than CLOCK_RESTART_S is the vehicle's clock restarting: taken, counted
    assert tel.handle(_odometry(int((2.01 - CLOCK_RESTART_S - 0.5) * 1e6), 5.0), 0.02)
    assert tel.clock_restarts == 1 and tel.snapshot().pos_enu_m[1] == 5.0
    # LOCAL_POSITION_NED and ATTITUDE_QUATERNION are judged each by its own newest
    from offboard.link.telemetry import Source

    tel = Telemetry(Source.POSITION_AND_ATTITUDE)
    lp = mav.MAVLink_local_position_ned_message
    att = mav.MAVLink_attitude_quaternion_message
    assert tel.handle(lp(1000, 1.0, 0, 0, 0, 0, 0), 0.0)
    assert tel.handle(att(990, 1, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0]), 0.0)  # older than the position: its own type
    assert not tel.handle(lp(990, 9.0, 0, 0, 0, 0, 0), 0.0)
    assert not tel.handle(att(980, 1, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0]), 0.0)
    assert tel.snapshot().pos_enu_m[1] == 1.0 and tel.stale == 2


# ---- replayed signed frames after a restart ---------------------------------------------------


def _captured_arm_frame(tmp_path, state):
    """Fly one run of the vehicle with the key: arm with a signed frame, keep its bytes, disarm."""
    with VehicleThread("px4", signing_key=KEY, client_key=KEY, signing_state=state) as vt:
        c = vt.client
        assert wait_heartbeat(c) is not None
        frame = c.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.mav)
        c.write(frame)
        assert until(lambda: vt.vehicle.armed)
        assert command_ack(c, ARM, 0).result == mav.MAV_RESULT_ACCEPTED
    return frame


def _replay_to_a_restarted_vehicle(frame: bytes, state) -> SimpleNamespace:
    with VehicleThread("px4", signing_key=KEY, client_key=KEY, signing_state=state) as vt:
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind((LOOPBACK, 0))  # a stranger with a recording, not the vehicle's client
        for _ in range(3):
            raw.sendto(frame, (LOOPBACK, vt.port))
        counters = vt.vehicle.server_socket.counters
        until(lambda: counters["rejected_replayed"] >= 3, 2.0)
        time.sleep(0.1)
        out = SimpleNamespace(armed=vt.vehicle.armed, replayed=counters["rejected_replayed"])
        c = vt.client  # the key's owner still commands the restarted vehicle
        assert wait_heartbeat(c) is not None
        out.fresh = command_ack(c, ARM, 1).result
        raw.close()
    return out


def test_signed_frames_from_a_flight_are_refused_by_the_vehicle_restarted_with_the_same_key(tmp_path):
    frame = _captured_arm_frame(tmp_path, None)
    r = _replay_to_a_restarted_vehicle(frame, None)  # no state file: the wall clock is the floor
    assert not r.armed and r.replayed == 3 and r.fresh == mav.MAV_RESULT_ACCEPTED


def test_the_signing_state_file_refuses_replays_without_a_wall_clock(tmp_path, monkeypatch):
    """An autopilot without a real-time clock restarts its timestamp at 0: the stored timestamp is
    what refuses the replay (pymavlink alone would accept any frame then)."""
    state = tmp_path / "signing.state"
    frame = _captured_arm_frame(tmp_path, state)
    stored = signing_state.load_timestamp(state)
    frame_ts = int.from_bytes(frame[-12:-6], "little")
    assert stored >= frame_ts  # never behind what it accepted
    monkeypatch.setattr(signing_state, "wall_clock_timestamp", lambda now_s=None: 0)
    r = _replay_to_a_restarted_vehicle(frame, state)
    assert not r.armed and r.replayed == 3 and r.fresh == mav.MAV_RESULT_ACCEPTED
    assert signing_state.load_timestamp(state) > stored


def test_a_bad_signing_state_file_is_one_line_and_exit_2(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "state"
    bad.write_text("not a number\n")
    for extra in (["--signing-state", str(bad)], ["--signing-state", str(tmp_path)]):
        p = subprocess.run(
            [sys.executable, "-m", "sim", "--personality", "px4", "--signing-key", KEY.hex(), *extra],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr


# ---- a link that reorders telemetry -----------------------------------------------------------


class SwapProxy:
    """runner <-> proxy <-> vehicle over UDP. Of the datagrams carrying ODOMETRY from the vehicle,
    mode "swap" delivers every two in the opposite order (the first is held until the second has
    gone, at most HOLD_S), "drop" drops every second one (the same samples lost, none late), "pass"
    forwards them all. Everything else passes at once. Frames are parsed by hand."""

    HOLD_S = 0.05

    def __init__(self, runner_port: int, mode: str):
        self.runner_port, self.mode = runner_port, mode
        self.to_vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_vehicle.bind((LOOPBACK, 0))
        self.to_runner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_runner.bind((LOOPBACK, 0))
        self.vehicle_side_port = self.to_vehicle.getsockname()[1]
        self.vehicle_addr = None
        self.swapped = 0
        self._held: tuple[float, bytes] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="swap-proxy", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)
        self.to_vehicle.close()
        self.to_runner.close()

    def _to_runner(self, data: bytes) -> None:
        self.to_runner.sendto(data, (LOOPBACK, self.runner_port))

    def _from_vehicle(self, data: bytes, now: float) -> None:
        if self.mode == "pass" or not any(msgid == MSG_ODOMETRY for msgid, *_ in frames_of(data)):
            self._to_runner(data)
        elif self._held is None:
            self._held = (now, data)
        else:
            if self.mode == "swap":  # the second on time, then the first, late
                self._to_runner(data)
                self._to_runner(self._held[1])
            self._held = None  # "drop": the first went on time (_run), the second is lost
            self.swapped += 1

    def _run(self) -> None:
        socks = [self.to_vehicle, self.to_runner]
        while not self._stop.is_set():
            r, _, _ = select.select(socks, [], [], 0.005)
            now = time.monotonic()
            for s in r:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if s is self.to_vehicle:
                    self.vehicle_addr = addr
                    self._from_vehicle(data, now)
                elif self.vehicle_addr is not None:
                    self.to_vehicle.sendto(data, self.vehicle_addr)
            if self._held is not None and self.mode == "drop":
                self._to_runner(self._held[1])  # the first of a pair on time; the second is dropped
                self._held = (now, b"")
            if self._held is not None and self._held[1] and now - self._held[0] > self.HOLD_S:
                self._to_runner(self._held[1])
                self._held = None


def fly_through(mode: str, duration_s: float = 12.0):
    from runner_support import PAPER

    from offboard.link.link import Link
    from offboard.records.flight_log import metrics_of
    from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
    from sim.vehicle_process import SimVehicle

    cfg = config.load(PAPER, "best")
    port = free_port()
    with (
        SwapProxy(port, mode) as proxy,
        SimVehicle("px4", PAPER, "best", spawn="hover", lockstep=False, udp_target_port=proxy.vehicle_side_port),
    ):
        link = Link(parse_endpoint(f"udpin:{LOOPBACK}:{port}"))
        try:
            settings = RunnerSettings.from_config(cfg, pacing=Pacing.REALTIME, duration_s=duration_s)
            result = Runner(cfg, settings, link).run()
        finally:
            link.close()
    assert result.outcome is Outcome.COMPLETED, result.reason
    m, _rec, _scn = metrics_of(result, cfg)
    return SimpleNamespace(
        rms_m=m["rms_position_error_m"],
        steady_m=max(abs(e) for e in m["steady_state_error_m"]),
        swapped=proxy.swapped,
        stale=link.telemetry.stale,
        summary_stale=result.info["link_counters"]["telemetry_older_dropped"],
    )


@pytest.mark.slow  # two 12 s real-time flights; the dropping itself is tested above, by default
def test_a_link_that_swaps_adjacent_telemetry_datagrams_costs_no_more_than_losing_the_late_ones():
    """Real time, PX4 personality, the paper's scenario for 12 s. Every second ODOMETRY datagram
    arrives after the next one: the late sample is dropped by its timestamp (before, it replaced
    the newer state, and the RMS error rose from ~0.03 mm to ~17 mm). A late sample is no use to
    a controller that does not extrapolate, so the figure to hold is that of the same link losing
    those samples instead: measured 0.50 / 0.51 mm RMS, 8.7 / 9.1 mm steady state (swapped: 0.54 /
    0.90 mm, 8.8 / 9.4 mm)."""
    lost = fly_through("drop")
    late = fly_through("swap")
    assert late.swapped > 500 and late.stale >= 0.95 * late.swapped  # every late sample discarded
    assert lost.stale == 0
    assert late.summary_stale == late.stale  # and the summary counts them
    assert late.steady_m <= 1.5 * lost.steady_m
    assert late.rms_m <= 3e-3  # 17 mm when late samples overwrote newer ones
