"""The real CLI flying a SITL as a subprocess, with what the tier's tests and bench_real need
around it: temp configs, watching a flight on a second link, and a proxy that freezes the link.

Test support: it runs `offboard` as a user would and reads only its exit code, its summary.json
and its files.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sitl.autopilots import LOOPBACK, Autopilot
from sitl.peer import M, SecondLink

ROOT = Path(__file__).resolve().parents[2]
OFFBOARD_MODE = {"px4": "OFFBOARD", "ardupilot": "GUIDED_NOGPS"}
HOLD_MODE = {"px4": "AUTO.LOITER", "ardupilot": "BRAKE"}  # a ground station's hold (SITL has no RC: LOITER descends)
TAKEOFF_HEIGHT_M = {"px4": 2.0, "ardupilot": 3.0}  # the shipped configs' initial_position_m z


def offboard_argv() -> list[str]:
    """The installed `offboard` console script next to this interpreter, else `python -m`."""
    script = Path(sys.executable).parent / "offboard"
    return [str(script)] if script.exists() else [sys.executable, "-m", "offboard_cli"]


def config_with(base: Path, extra: str, path: Path) -> Path:
    """A copy of a shipped config with `extra` TOML appended (new top-level tables, e.g.
    "[fence]\\nenabled = true"); relative file names in it still resolve (none of the shipped
    configs' presets used here reads a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(base.read_text() + "\n# ---- added by the SITL tier ----\n" + extra.strip() + "\n")
    return path


@dataclass
class Run:
    """One `offboard ...` process: its log dir, summary path, stdout/stderr files."""

    argv: list[str]
    log_dir: Path
    json_path: Path
    proc: subprocess.Popen
    started_at: float
    timeout_s: float
    stderr_path: Path
    stdout_path: Path
    rc: int | None = None
    wall_s: float | None = None

    def poll(self) -> int | None:
        if self.rc is None and self.proc.poll() is not None:
            self.rc = self.proc.returncode
            self.wall_s = time.monotonic() - self.started_at
        return self.rc

    def overdue(self) -> bool:
        return time.monotonic() - self.started_at > self.timeout_s

    def wait(self, link: SecondLink | None = None, tick: Callable[[], None] | None = None) -> int:
        """Until it exits (pumping `link` meanwhile); killed (its process group) past its timeout."""
        while self.poll() is None:
            if self.overdue():
                self.kill(signal.SIGKILL)
                self.proc.wait(10)
                self.poll()
                raise TimeoutError(f"offboard did not finish within {self.timeout_s:.0f} s: {' '.join(self.argv)}")
            if link is not None:
                link.pump(0.05)
            else:
                time.sleep(0.05)
            if tick is not None:
                tick()
        assert self.rc is not None
        return self.rc

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """Signal the runner by its own PID (and its group, which it leads)."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, sig)

    @property
    def summary(self) -> dict | None:
        try:
            return json.loads(self.json_path.read_text())
        except (OSError, ValueError):
            return None

    @property
    def stderr(self) -> str:
        try:
            return self.stderr_path.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, lines: int = 30) -> str:
        return "\n".join(self.stderr.splitlines()[-lines:])

    def __repr__(self) -> str:
        return f"Run({' '.join(self.argv[1:3])}, exit {self.rc})"

    def describe(self) -> str:
        s = self.summary or {}
        return (
            f"exit {self.rc}, outcome {s.get('outcome')!r}, reason {s.get('reason')!r}; "
            f"last stderr lines:\n{self.tail(12)}"
        )


def start_cli(args: list[str], log_dir: Path, timeout_s: float, quiet: bool = True) -> Run:
    """`offboard ARGS --log-dir LOG_DIR --json LOG_DIR/summary.json [--quiet]` from the repo root,
    its own process group; stdout/stderr to files in LOG_DIR's parent."""
    log_dir.parent.mkdir(parents=True, exist_ok=True)
    json_path = log_dir / ("fleet.json" if args and args[0] == "fleet" else "summary.json")
    argv = offboard_argv() + args + ["--log-dir", str(log_dir), "--json", str(json_path)]
    if quiet:
        argv.append("--quiet")
    out, err = log_dir.parent / f"{log_dir.name}.stdout", log_dir.parent / f"{log_dir.name}.stderr"
    env = dict(os.environ, MPLBACKEND="Agg")
    with open(out, "wb") as fo, open(err, "wb") as fe:
        proc = subprocess.Popen(
            argv, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=fo, stderr=fe, start_new_session=True
        )
    return Run(argv, log_dir, json_path, proc, time.monotonic(), timeout_s, err, out)


def fly_args(ap: Autopilot, *extra: str, config: Path | None = None, connect: str | None = None) -> list[str]:
    return ["fly", "--connect", connect or ap.connect, "--config", str(config or ap.config), *extra]


# ---- watching a flight ----------------------------------------------------------------------


def in_flight(link: SecondLink, kind: str, min_height_m: float) -> bool:
    """Armed, in the runner's offboard mode, at least min_height_m above the take-off point."""
    if not (link.armed and link.mode == OFFBOARD_MODE[kind] and link.positions):
        return False
    ground = ground_height(link)
    return link.positions[-1].z_up_m - ground >= min_height_m


def ground_height(link: SecondLink) -> float:
    """The local position's height before take-off (PX4's local z is -0.3 to -0.6 m on the ground)."""
    return link.positions[0].z_up_m if link.positions else 0.0


def wait_in_flight(
    link: SecondLink, run: Run, kind: str, hold_s: float, timeout_s: float, also: tuple[SecondLink, ...] = ()
) -> bool:
    """Pump until the vehicle has been in flight (in_flight) for hold_s; False when the runner
    exited first or timeout_s passed. The links in `also` are pumped too."""
    since: float | None = None
    end = time.monotonic() + timeout_s
    height = 0.75 * TAKEOFF_HEIGHT_M[kind]
    while time.monotonic() < end and run.poll() is None:
        link.pump(0.05)
        for other in also:
            other.pump(0.0)
        if in_flight(link, kind, height):
            since = since or time.monotonic()
            if time.monotonic() - since >= hold_s:
                return True
        else:
            since = None
    return False


@dataclass
class Descent:
    """What the vehicle did after a fault, from the second link's samples."""

    fastest_descent_m_s: float
    lowest_height_m: float
    final_height_m: float
    final_mode: str | None
    final_armed: bool | None
    final_landed_state: int | None  # EXTENDED_SYS_STATE.landed_state (1 on the ground, 2 in the air)
    modes: list[str] = field(default_factory=list)
    armed_modes: list[str] = field(default_factory=list)  # the modes while armed
    texts: list[str] = field(default_factory=list)  # the vehicle's STATUSTEXTs

    @property
    def landed(self) -> bool:
        """Disarmed, and on the ground by its own land detector when it reports one (the height
        is no test: PX4 SIH's estimate of it wanders by half a metre)."""
        return self.final_armed is False and self.final_landed_state in (None, M.MAV_LANDED_STATE_ON_GROUND)


def after(link: SecondLink, since: float) -> Descent:
    pos = [p for p in link.positions if p.t >= since]
    ground = ground_height(link)
    return Descent(
        fastest_descent_m_s=max((-p.vz_up_m_s for p in pos), default=0.0),
        lowest_height_m=min((p.z_up_m - ground for p in pos), default=float("nan")),
        final_height_m=(pos[-1].z_up_m - ground) if pos else float("nan"),
        final_mode=link.mode,
        final_armed=link.armed,
        final_landed_state=link.landed_states[-1][1] if link.landed_states else None,
        modes=link.modes_seen(since),
        armed_modes=link.modes_seen(since, armed_only=True),
        texts=[text for t, text in link.texts if t >= since],
    )


# ---- a link that freezes ----------------------------------------------------------------------


class UdpFreezer:
    """Between the runner (udpin on `client_port`) and PX4's offboard link: takes PX4's datagrams
    on PX4's remote port and passes them on to the runner, and the runner's back from that same
    port, so PX4 keeps its peer. `freeze()`: nothing passes either way from then on."""

    def __init__(self, vehicle_remote_port: int, vehicle_port: int):
        self.vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle.bind((LOOPBACK, vehicle_remote_port))
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client.bind((LOOPBACK, 0))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind((LOOPBACK, 0))
            self.client_port = probe.getsockname()[1]
        self.vehicle_addr = (LOOPBACK, vehicle_port)
        self.frozen = threading.Event()
        self.stopped = threading.Event()
        self.passed = {"to_runner": 0, "to_vehicle": 0, "dropped": 0}
        self.thread = threading.Thread(target=self._run, daemon=True)

    @property
    def connect(self) -> str:
        return f"udpin:{LOOPBACK}:{self.client_port}"

    def start(self) -> UdpFreezer:
        self.thread.start()
        return self

    def freeze(self) -> None:
        self.frozen.set()

    def close(self) -> None:
        self.stopped.set()
        self.thread.join(2)
        self.vehicle.close()
        self.client.close()

    def _run(self) -> None:
        while not self.stopped.is_set():
            ready, _, _ = select.select([self.vehicle, self.client], [], [], 0.1)
            for sock in ready:
                try:
                    data, _addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if self.frozen.is_set():
                    self.passed["dropped"] += 1
                elif sock is self.vehicle:
                    self.client.sendto(data, (LOOPBACK, self.client_port))
                    self.passed["to_runner"] += 1
                else:
                    self.vehicle.sendto(data, self.vehicle_addr)
                    self.passed["to_vehicle"] += 1


class TcpFreezer:
    """Between the runner (tcp client of `client_port`) and ArduPilot's SERIAL0: one connection
    relayed both ways. `freeze()`: bytes read from then on are dropped, both ways (the
    connections stay open, as a radio link that stops carrying)."""

    def __init__(self, vehicle_port: int):
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((LOOPBACK, 0))
        self.listener.listen(1)
        self.client_port = self.listener.getsockname()[1]
        self.vehicle_port = vehicle_port
        self.frozen = threading.Event()
        self.stopped = threading.Event()
        self.passed = {"to_runner": 0, "to_vehicle": 0, "dropped": 0}
        self.thread = threading.Thread(target=self._run, daemon=True)

    @property
    def connect(self) -> str:
        return f"tcp:{LOOPBACK}:{self.client_port}"

    def start(self) -> TcpFreezer:
        self.thread.start()
        return self

    def freeze(self) -> None:
        self.frozen.set()

    def close(self) -> None:
        self.stopped.set()
        self.thread.join(2)
        self.listener.close()

    def _run(self) -> None:
        self.listener.settimeout(0.2)
        runner = None
        while runner is None and not self.stopped.is_set():
            with contextlib.suppress(TimeoutError):
                runner, _ = self.listener.accept()
        if runner is None:
            return
        vehicle = socket.create_connection((LOOPBACK, self.vehicle_port), timeout=5)
        peer = {runner: vehicle, vehicle: runner}
        try:
            while not self.stopped.is_set():
                ready, _, _ = select.select([runner, vehicle], [], [], 0.1)
                for sock in ready:
                    data = sock.recv(65536)
                    if not data:
                        return
                    if self.frozen.is_set():
                        self.passed["dropped"] += len(data)
                        continue
                    peer[sock].sendall(data)
                    self.passed["to_runner" if sock is vehicle else "to_vehicle"] += len(data)
        except OSError:
            return
        finally:
            runner.close()
            vehicle.close()
