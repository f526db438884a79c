"""Support for the runner's tests: config variants written as TOML, and a fault-injecting UDP
proxy between the runner and the simulated vehicle. Loopback only. The proxy parses MAVLink 2
frames by hand (it must not share the code under test), with pymavlink's message ids."""

from __future__ import annotations

import math
import select
import socket
import struct
import threading
import time
import tomllib
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

import offboard_cli

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"
LOOPBACK = "127.0.0.1"

MSG_HEARTBEAT = mav.MAVLINK_MSG_ID_HEARTBEAT
MSG_COMMAND_ACK = mav.MAVLINK_MSG_ID_COMMAND_ACK
MSG_SET_ATTITUDE_TARGET = mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
MSG_ODOMETRY = mav.MAVLINK_MSG_ID_ODOMETRY


# ---- configs -------------------------------------------------------------------------------------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f'"{k}" = {_toml_value(x)}' for k, x in v.items()) + " }"
    raise TypeError(v)


def dump_toml(doc: dict) -> str:
    lines = [f"{k} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for section, table in doc.items():
        if not isinstance(table, dict) or section == "presets":
            continue
        lines.append(f"\n[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    for name, preset in doc.get("presets", {}).items():
        lines.append(f'\n[presets."{name}"]')
        lines += [f"{k} = {_toml_value(v)}" for k, v in preset.items()]
    return "\n".join(lines) + "\n"


def write_config(path: Path, base: Path = PAPER, **sections) -> Path:
    """A copy of `base` with the given tables updated key by key (e.g. runner={...})."""
    with open(base, "rb") as fh:
        doc = tomllib.load(fh)
    for section, values in sections.items():
        doc.setdefault(section, {}).update(values)
    path.write_text(dump_toml(doc))
    return path


# ---- MAVLink 2 frames, parsed by hand ---------------------------------------------------------


def frames_of(data: bytes):
    """(msgid, payload, start, end) of each MAVLink 2 frame in a datagram."""
    i, n = 0, len(data)
    while i + 12 <= n:
        if data[i] != 0xFD:
            i += 1
            continue
        length, incompat = data[i + 1], data[i + 2]
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        end = i + 10 + length + 2 + (13 if incompat & 1 else 0)
        yield msgid, data[i + 10 : i + 10 + length], i, end
        i = end


def heartbeat_mode(payload: bytes) -> tuple[int, int]:
    """(custom_mode, base_mode) of a HEARTBEAT payload (MAVLink 2 trims trailing zeros)."""
    p = payload + bytes(9 - len(payload)) if len(payload) < 9 else payload
    return struct.unpack_from("<I", p, 0)[0], p[6]


def attitude_target_floats(payload: bytes) -> tuple[float, ...]:
    """q[4], body rates[3], thrust of a SET_ATTITUDE_TARGET payload."""
    p = payload + bytes(39 - len(payload)) if len(payload) < 39 else payload
    return struct.unpack_from("<8f", p, 4)


class FaultProxy:
    """runner <-> proxy <-> vehicle over UDP, for the PX4 personality.

    The vehicle is started with --udp-target 127.0.0.1:<vehicle_side_port>; the runner listens on
    <runner_port> (udpin) and the proxy forwards the vehicle's datagrams there, and the runner's
    replies back to the vehicle. `drop_from_vehicle` is a set of message ids to drop (whole
    datagrams containing one); `drop_acks` drops that many COMMAND_ACKs. Heartbeat modes and the
    setpoints the runner sends are recorded with monotonic timestamps."""

    def __init__(self, runner_port: int):
        self.runner_port = runner_port
        self.to_vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_vehicle.bind((LOOPBACK, 0))
        self.to_runner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_runner.bind((LOOPBACK, 0))
        self.vehicle_side_port = self.to_vehicle.getsockname()[1]
        self.vehicle_addr = None
        self.drop_from_vehicle: set[int] = set()
        self.drop_acks = 0
        self.dropped = 0
        self.modes: list[tuple[float, int, int]] = []  # (t, custom_mode, base_mode)
        self.setpoints: list[tuple[float, tuple]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-proxy", daemon=True)
        self.lock = threading.Lock()

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.to_vehicle.close()
        self.to_runner.close()

    def inject_to_vehicle(self, data: bytes) -> None:
        if self.vehicle_addr is not None:
            self.to_vehicle.sendto(data, self.vehicle_addr)

    def setpoints_after(self, t: float) -> int:
        with self.lock:
            return sum(1 for ts, _ in self.setpoints if ts > t)

    def modes_after(self, t: float) -> list[int]:
        with self.lock:
            return [m for ts, m, _ in self.modes if ts > t]

    def _run(self) -> None:
        socks = [self.to_vehicle, self.to_runner]
        while not self._stop.is_set():
            r, _, _ = select.select(socks, [], [], 0.05)
            now = time.monotonic()
            for s in r:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if s is self.to_vehicle:  # from the vehicle
                    self.vehicle_addr = addr
                    drop = False
                    for msgid, payload, _a, _b in frames_of(data):
                        if msgid == MSG_HEARTBEAT:
                            with self.lock:
                                self.modes.append((now, *heartbeat_mode(payload)))
                        if msgid in self.drop_from_vehicle:
                            drop = True
                        if msgid == MSG_COMMAND_ACK and self.drop_acks > 0:
                            self.drop_acks -= 1
                            drop = True
                    if drop:
                        self.dropped += 1
                        continue
                    self.to_runner.sendto(data, (LOOPBACK, self.runner_port))
                else:  # from the runner
                    for msgid, payload, _a, _b in frames_of(data):
                        if msgid == MSG_SET_ATTITUDE_TARGET:
                            with self.lock:
                                self.setpoints.append((now, attitude_target_floats(payload)))
                    if self.vehicle_addr is not None:
                        self.to_vehicle.sendto(data, self.vehicle_addr)


def all_finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def wait_until(predicate, timeout_s: float, step_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


def assert_scenario_flown(scn, duration_s: float, rate_hz: float) -> None:
    """The scenario record (offboard.records.flight_log.metrics_of's) covers the whole duration at the
    rate: from t = 0 to duration_s, one row per period, never more. In lockstep a loaded host can
    merge a few periods into one (the vehicle steps on a setpoint the runner resends while it
    waits): up to 1 % of the rows may be missing (seen: 1193 of 1201); the duration may not."""
    t = scn.column("t")
    n = int(round(duration_s * rate_hz)) + 1
    assert abs(t[0]) < 1.0 / rate_hz and t[-1] >= duration_s - 1e-6, (t[0], t[-1])
    assert 0.99 * n <= len(t) <= n, (len(t), n)


class HookProxy:
    """runner <-> proxy <-> vehicle over UDP (PX4 personality), every datagram forwarded as it came,
    through two hooks run in the proxy's thread: `from_vehicle(data)` and `from_runner(data)` return
    the datagrams to forward instead (default: [data]); `inject_to_runner` / `inject_to_vehicle`
    send datagrams of a test's own, from the proxy's addresses (so the runner's pinned address and
    the vehicle's peer are the proxy's, as behind a router that merges several sources)."""

    def __init__(self, runner_port: int, from_vehicle=None, from_runner=None):
        self.runner_port = runner_port
        self.from_vehicle = from_vehicle or (lambda data: [data])
        self.from_runner = from_runner or (lambda data: [data])
        self.to_vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_vehicle.bind((LOOPBACK, 0))
        self.to_runner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_runner.bind((LOOPBACK, 0))
        self.vehicle_side_port = self.to_vehicle.getsockname()[1]
        self.vehicle_addr = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hook-proxy", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.to_vehicle.close()
        self.to_runner.close()

    def inject_to_runner(self, data: bytes) -> None:
        self.to_runner.sendto(data, (LOOPBACK, self.runner_port))

    def inject_to_vehicle(self, data: bytes) -> None:
        if self.vehicle_addr is not None:
            self.to_vehicle.sendto(data, self.vehicle_addr)

    def _run(self) -> None:
        socks = [self.to_vehicle, self.to_runner]
        while not self._stop.is_set():
            r, _, _ = select.select(socks, [], [], 0.05)
            for s in r:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if s is self.to_vehicle:
                    self.vehicle_addr = addr
                    for out in self.from_vehicle(data):
                        self.inject_to_runner(out)
                else:
                    for out in self.from_runner(data):
                        self.inject_to_vehicle(out)


def run_cli(capsys, *args) -> tuple[int, str]:
    """offboard_cli.main(args) in-process: (exit code, the last line of stderr); no traceback."""
    try:
        code = offboard_cli.main(list(args))
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert lines, "no message"
    return code, lines[-1]
