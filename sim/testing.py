"""Helpers for protocol tests and benchmarks: run a vehicle in a thread or a subprocess on
loopback with free ports, and talk to it with pymavlink (MAVLink 2) as any client would.

Loopback only: every socket here is bound to or aimed at 127.0.0.1.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import math
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import loading as config
from sim.parent_death import child_env
from sim.server_socket import SocketSpec, Transport
from sim.vehicle import Vehicle, VehicleOptions

LOOPBACK = "127.0.0.1"
CLIENT_SYSID = 255
CLIENT_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER, a ground station


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def config_with(vehicle: dict | None = None, preset: str | None = None):
    """The default config with [vehicle] keys replaced (tests' ground height, etc.)."""
    cfg = config.load(preset=preset)
    if vehicle:
        tables = dict(cfg.tables)
        tables["vehicle"] = {**cfg.tables["vehicle"], **vehicle}
        cfg = replace(cfg, tables=tables)
    return cfg


def connect_udp_client(port: int = 0, signing_key: bytes | None = None):
    """A pymavlink client listening on 127.0.0.1:port (0: any free port); returns (conn, port)."""
    conn = mavutil.mavlink_connection(
        f"udpin:{LOOPBACK}:{port}", source_system=CLIENT_SYSID, source_component=CLIENT_COMPID, dialect="ardupilotmega"
    )
    bound = conn.port.getsockname()[1]
    if signing_key is not None:
        conn.setup_signing(signing_key, sign_outgoing=True)
    return conn, bound


class VehicleThread:
    """A vehicle served by a thread of this process, with a connected pymavlink client.

    PX4: the vehicle binds a free UDP port and sends to the client's port. ArduPilot: the vehicle
    is a TCP server on a free port and the client connects to it.
    """

    def __init__(  # noqa: PLR0913 (the keyword options of a harness)
        self,
        personality: str = "px4",
        spawn: str = "ground",
        lockstep: bool = False,
        speed_up: float = 1.0,
        signing_key: bytes | None = None,
        client_key: bytes | None = None,
        vehicle_keys: dict | None = None,
        sysid: int = 1,
        connect: bool = True,
        preset: str | None = None,
        lockstep_idle_s: float = 1.0,
        signing_state: Path | None = None,
    ):
        """lockstep_idle_s: wall time without a setpoint before lockstep falls back to real time.
        Longer than the vehicle's 75 ms default because the test client shares this process (and a
        busy machine) with the vehicle: a slow client turn must not advance simulated time."""
        self.personality = personality
        self.cfg = config_with(vehicle_keys, preset)
        self.opts: dict[str, Any] = dict(
            personality=personality,
            spawn=spawn,
            lockstep=lockstep,
            speed_up=speed_up,
            sysid=sysid,
            signing_key=signing_key,
            lockstep_idle_s=lockstep_idle_s,
            signing_state=signing_state,
        )
        self.client_key = client_key
        self.connect = connect
        self.vehicle: Vehicle | None = None
        self.client = None
        self._thread: threading.Thread | None = None

    def __enter__(self) -> VehicleThread:
        if self.personality == "px4":
            self.client, cport = connect_udp_client(0, self.client_key)
            spec = SocketSpec(Transport.UDP, (LOOPBACK, 0), (LOOPBACK, cport))
        else:
            spec = SocketSpec(Transport.TCP, (LOOPBACK, 0))
        self.vehicle = Vehicle(self.cfg, VehicleOptions(server_socket=spec, **self.opts))
        self.vehicle.start()
        self._thread = threading.Thread(target=self.vehicle.serve, name="vehicle", daemon=True)
        self._thread.start()
        if self.personality != "px4" and self.connect:
            self.client = self.connect_tcp()
        return self

    def connect_tcp(self):
        port = self.vehicle.server_socket.bound[1]
        conn = mavutil.mavlink_connection(
            f"tcp:{LOOPBACK}:{port}",
            source_system=CLIENT_SYSID,
            source_component=CLIENT_COMPID,
            dialect="ardupilotmega",
            autoreconnect=False,
            retries=20,
        )
        if self.client_key is not None:
            conn.setup_signing(self.client_key, sign_outgoing=True)
        return conn

    def is_alive(self) -> bool:
        """The vehicle's thread is still serving."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def port(self) -> int:
        assert self.vehicle is not None and self.vehicle.server_socket.bound is not None
        return self.vehicle.server_socket.bound[1]

    def __exit__(self, *exc) -> None:
        if self.vehicle is not None:
            self.vehicle.stop()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self.client is not None:
            try:
                self.client.close()
            except Exception:
                pass
        if self.vehicle is not None:
            self.vehicle.close()


class VehicleProcess:
    """`python -m sim ...` as a subprocess; waits for the ready line; stopped by its own PID
    (SIGTERM, then SIGKILL) on exit, whatever happened in the test."""

    def __init__(self, args: list[str], ready_timeout_s: float = 20.0):
        self.args = args
        self.ready_timeout_s = ready_timeout_s
        self.proc: subprocess.Popen | None = None
        self.ready_line = ""
        self.output: list[str] = []

    def __enter__(self) -> VehicleProcess:
        root = Path(__file__).resolve().parent.parent
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim", *self.args],
            cwd=root,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=child_env(),  # it dies with this process (sim.parent_death)
        )
        assert self.proc.stdout is not None and self.proc.stderr is not None
        deadline = time.monotonic() + self.ready_timeout_s
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if sel.select(timeout=0.2):
                line = self.proc.stdout.readline()
                if not line:
                    break
                self.output.append(line)
                if line.startswith("vehicle ready:"):
                    self.ready_line = line.strip()
                    break
            if self.proc.poll() is not None:
                break
        sel.close()
        if not self.ready_line:
            err = self.proc.stderr.read() if self.proc.poll() is not None else ""
            self.__exit__()
            raise RuntimeError(f"vehicle did not become ready: {''.join(self.output)} {err}")
        return self

    def stop(self, timeout_s: float = 5.0) -> int:
        if self.proc is None or self.proc.poll() is not None:
            return self.proc.returncode if self.proc else 0
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(timeout_s)

    def __exit__(self, *exc) -> None:
        self.stop()
        if self.proc is not None:
            for f in (self.proc.stdout, self.proc.stderr):
                try:
                    if f is not None:
                        f.close()
                except Exception:
                    pass


# ---- client helpers ---------------------------------------------------------------------------


def wait_msg(conn, kind, timeout_s: float = 5.0, cond=None):
    """The next message of type `kind` (a name or a list of names) satisfying cond, or None."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=max(0.01, min(0.2, deadline - time.monotonic())))
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def drain(conn) -> None:
    while conn.recv_match(blocking=False) is not None:
        pass


def command_long(conn, command: int, *params: float, target_system: int = 1, target_component: int = 1) -> None:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(target_system, target_component, command, 0, *p)


def command_ack(conn, command: int, *params: float, timeout_s: float = 3.0, **kw):
    """Send a COMMAND_LONG and return its COMMAND_ACK (or None)."""
    command_long(conn, command, *params, **kw)
    return wait_msg(conn, "COMMAND_ACK", timeout_s, lambda m: m.command == command)


def wait_heartbeat(conn, timeout_s: float = 5.0, cond=None):
    return wait_msg(conn, "HEARTBEAT", timeout_s, cond)


def set_attitude_target(
    conn,
    q_wxyz=(1.0, 0.0, 0.0, 0.0),
    thrust: float = 0.5,
    type_mask: int = 0,
    rates_frd=(0.0, 0.0, 0.0),
    target_system: int = 1,
    target_component: int = 1,
    time_boot_ms: int = 0,
) -> None:
    conn.mav.set_attitude_target_send(
        time_boot_ms,
        target_system,
        target_component,
        type_mask,
        list(q_wxyz),
        rates_frd[0],
        rates_frd[1],
        rates_frd[2],
        thrust,
    )


def set_attitude_target_thrust_body(
    conn,
    thrust_body,
    q_wxyz=(1.0, 0.0, 0.0, 0.0),
    thrust: float = 0.0,
    type_mask: int = 32,
    target_system: int = 1,
    target_component: int = 1,
) -> None:
    """SET_ATTITUDE_TARGET with the thrust_body extension (not in the installed dialect): the
    payload is extended by 12 bytes and the frame re-checksummed by hand."""
    import struct

    m = mav.MAVLink_set_attitude_target_message(
        0, target_system, target_component, type_mask, list(q_wxyz), 0.0, 0.0, 0.0, thrust
    )
    base = m.pack(conn.mav)  # MAVLink 2 frame, trailing zeros truncated
    payload_len = base[1]
    payload = bytes(base[10 : 10 + payload_len]).ljust(39, b"\x00") + struct.pack("<fff", *thrust_body)
    header = bytes([0xFD, len(payload), 0, 0, base[4], base[5], base[6]]) + bytes(base[7:10])
    crc = mavutil.x25crc(header[1:] + payload)
    crc.accumulate(bytes([m.crc_extra]))
    conn.write(header + payload + struct.pack("<H", crc.crc))


def q_of_euler_ned(roll_rad: float, pitch_rad: float, yaw_rad: float):
    from offboard.conversions.frames import matrix_from_euler_zyx, quat_wxyz_from_matrix

    return quat_wxyz_from_matrix(matrix_from_euler_zyx(roll_rad, pitch_rad, yaw_rad))


def finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def latest(conn, kind, timeout_s: float = 3.0, cond=None):
    """The first message of `kind` sent after now (older buffered ones are dropped)."""
    drain(conn)
    return wait_msg(conn, kind, timeout_s, cond)


def until(predicate, timeout_s: float = 3.0, poll_s: float = 0.01) -> bool:
    """Wait until predicate() is true (for state the vehicle thread changes)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())
