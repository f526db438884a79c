"""The runner killed (SIGKILL, by its PID) while the vehicle flies toward a bound, watched on the
link: shared by tests/test_fence.py and benchmarks/plot_fence_kill.py (its figure).

Loopback only, free ports; the vehicle and the runner are processes stopped by their PIDs.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav
from runner_support import ROOT, write_config

from offboard.link.fence import polygon_enu_m
from offboard.link.mission import MissionItem
from offboard.link.modes import PX4_HOLD, PX4_OFFBOARD, CopterMode
from sim.vehicle_process import SimVehicle, free_port

LOOPBACK = "127.0.0.1"
FENCE = mav.MAV_MISSION_TYPE_FENCE
MARGIN_M = 0.3  # the fence: the bounds + this
BOUND_EAST_M = 2.2  # configs/paper.toml's bounds, about the scenario origin


class Tap:
    """runner <-> tap <-> vehicle, decoding both directions with pymavlink: the vehicle's position,
    modes and texts, and the fence the runner uploaded. PX4 (UDP): the vehicle sends to the tap's
    port, the tap to the runner's. ArduPilot (TCP): the runner connects to the tap, the tap to the
    vehicle; when the runner dies the tap keeps the vehicle's side open (as a radio link would)."""

    def __init__(self, personality: str, runner_port: int = 0):
        self.udp = personality == "px4"
        self.runner_port = runner_port
        kind = socket.SOCK_DGRAM if self.udp else socket.SOCK_STREAM
        self.vehicle_side = socket.socket(socket.AF_INET, kind)
        self.vehicle_side.bind((LOOPBACK, 0))
        self.runner_side = socket.socket(socket.AF_INET, kind)
        self.runner_side.bind((LOOPBACK, 0))
        if not self.udp:
            self.runner_side.listen(1)
        self.port = (self.vehicle_side if self.udp else self.runner_side).getsockname()[1]
        self.from_vehicle, self.from_runner = mav.MAVLink(None), mav.MAVLink(None)
        self.vehicle_addr = None
        self.lock = threading.Lock()
        self.positions: list[tuple[float, float, float, float]] = []  # (t, east m, east m/s, vehicle s)
        self.modes: list[tuple[float, int]] = []
        self.texts: list[tuple[float, str]] = []
        self.fence_items: dict[int, MissionItem] = {}
        self.home = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tap", daemon=True)

    def start(self, vehicle_tcp_port: int = 0) -> Tap:
        if not self.udp:
            self.vehicle_side.connect((LOOPBACK, vehicle_tcp_port))
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.vehicle_side.close()
        self.runner_side.close()

    def _run(self) -> None:
        runner = None  # TCP: the runner's connection
        while not self._stop.is_set():
            socks = [self.vehicle_side, self.runner_side if self.udp or runner is None else runner]
            ready, _, _ = select.select(socks, [], [], 0.05)
            for s in ready:
                if not self.udp and s is self.runner_side:
                    runner, _ = s.accept()
                    continue
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    data, addr = b"", None
                if s is self.vehicle_side:
                    self._from_vehicle(data, addr, runner)
                elif not data:  # the runner's TCP connection closed (it was killed)
                    runner.close()
                    runner = None
                else:
                    self._from_runner(data)

    def _from_vehicle(self, data: bytes, addr, runner) -> None:
        now = time.monotonic()
        if self.udp:
            self.vehicle_addr = addr
            self.runner_side.sendto(data, (LOOPBACK, self.runner_port))
        elif runner is not None:
            try:
                runner.sendall(data)
            except OSError:
                pass
        for m in self.from_vehicle.parse_buffer(data) or []:
            self._vehicle_says(now, m)

    def _from_runner(self, data: bytes) -> None:
        if self.udp and self.vehicle_addr is not None:
            self.vehicle_side.sendto(data, self.vehicle_addr)
        elif not self.udp:
            self.vehicle_side.sendall(data)
        for m in self.from_runner.parse_buffer(data) or []:
            if m.get_type() == "MISSION_ITEM_INT" and m.mission_type == FENCE:
                self.fence_items[m.seq] = MissionItem(m.command, m.frame, m.param1, x=m.x, y=m.y)

    def _vehicle_says(self, now: float, m) -> None:
        kind = m.get_type()
        with self.lock:
            if kind == "LOCAL_POSITION_NED":
                self.positions.append((now, m.y, m.vy, m.time_boot_ms * 1e-3))
            elif kind == "HEARTBEAT" and m.get_srcSystem() == 1:
                self.modes.append((now, m.custom_mode))
            elif kind == "STATUSTEXT":
                self.texts.append((now, m.text))
            elif kind == "HOME_POSITION":
                self.home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3, m.x, m.y, m.z)

    def latest(self):
        with self.lock:
            return (self.modes[-1][1] if self.modes else None), (self.positions[-1] if self.positions else None)


# per personality: the mode the runner flies in, the fence's hold, its breach text, the failsafe's text
KILL = {
    "px4": (PX4_OFFBOARD, PX4_HOLD, "Geofence violation", "no offboard signal"),
    "ardupilot": (int(CopterMode.GUIDED_NOGPS), int(CopterMode.BRAKE), "Fence Breached", None),
}


def _kill_when_heading_east(tap: Tap, runner: subprocess.Popen, flying: int) -> tuple[float, tuple]:
    """SIGKILL the runner (by its PID) while the vehicle heads east at > 1 m/s inside the box:
    (the monotonic time, the newest position sample then)."""
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and runner.poll() is None:
        time.sleep(0.002)
        mode, p = tap.latest()
        if mode == flying and p is not None and -1.5 < p[1] < 0.0 and p[2] > 1.0:
            os.kill(runner.pid, signal.SIGKILL)
            return time.monotonic(), p
    raise AssertionError("the vehicle never headed east fast enough while the runner flew it")


@dataclass
class KillRun:
    """What the link showed: positions (t, east m, east m/s, vehicle s), modes (t, custom_mode),
    texts (t, text), the fence the runner uploaded and the vehicle's home, the kill's time and the
    position then; the monotonic clock throughout."""

    personality: str
    killed_s: float
    at_kill: tuple
    positions: list = field(default_factory=list)
    modes: list = field(default_factory=list)
    texts: list = field(default_factory=list)
    fence_items: list = field(default_factory=list)
    home: tuple | None = None

    @property
    def fence_east_m(self) -> float:
        return max(e for e, _ in polygon_enu_m(self.fence_items, self.home))


def fly_and_kill(personality: str, work: Path) -> KillRun:
    """A figure at twice the paper's speed, the fence at the bounds + MARGIN_M; ArduPilot with its
    defaults (GUID_TIMEOUT 3 s: the last setpoint is flown 3 s on), PX4 with COM_OF_LOSS_T = 3 s
    (its 1 s default would hand over to Position first). The runner is killed while the vehicle
    heads east at > 1 m/s; then the link is watched until the vehicle holds and has stopped."""
    hold = KILL[personality][1]
    cfg_path = write_config(
        work / "kill.toml", trajectory={"omega_rad_s": 1.0}, fence={"enabled": True, "margin_m": MARGIN_M}
    )
    runner_port = free_port()
    tap = Tap(personality, runner_port)
    runner = None
    try:
        target = tap.port if tap.udp else None  # PX4: the vehicle sends to the tap
        with SimVehicle(personality, cfg_path, "best", spawn="hover", udp_target_port=target) as v:
            if tap.udp:
                tap.start()
                gcs = mavutil.mavlink_connection(f"udpout:{LOOPBACK}:{v.vehicle_port}", source_system=200)
                gcs.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 3.0, mav.MAV_PARAM_TYPE_REAL32)
                answer = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0)
                gcs.close()
                assert answer is not None and answer.param_value == 3.0
                connect = f"udpin:{LOOPBACK}:{runner_port}"
            else:
                tap.start(v.vehicle_port)
                connect = f"tcp:{LOOPBACK}:{tap.port}"
            args = ["fly", "--connect", connect, "--config", str(cfg_path), "--lockstep", "--quiet"]
            args += ["--log-dir", str(work / "run")]
            runner = subprocess.Popen([sys.executable, "-m", "offboard_cli", *args], cwd=ROOT)
            killed_s, at_kill = _kill_when_heading_east(tap, runner, KILL[personality][0])
            until = time.monotonic() + 8.0
            while time.monotonic() < until:  # until held for 0.5 s and stopped
                time.sleep(0.05)
                with tap.lock:
                    held = [t for t, m in tap.modes if t > killed_s and m == hold]
                    last = tap.positions[-1]
                if held and last[0] > held[0] + 0.5 and abs(last[2]) < 0.1:
                    break
    finally:
        if runner is not None and runner.poll() is None:
            os.kill(runner.pid, signal.SIGKILL)
        if runner is not None:
            runner.wait(5.0)
        tap.close()
    items = [tap.fence_items[k] for k in sorted(tap.fence_items)]
    return KillRun(personality, killed_s, at_kill, tap.positions, tap.modes, tap.texts, items, tap.home)
