"""The simulated vehicle as its own process on 127.0.0.1 with free ports, for `offboard sim`, the
tests and the benchmark. Started with `python -m sim`, ready when it prints `vehicle ready:`,
stopped by its PID (SIGTERM, then SIGKILL) whatever happens to the caller, and gone when the caller
is (SIGKILL included: sim.parent_death). It runs in its own session so that a Ctrl-C meant for the
runner does not kill it first.

PX4 personality: the vehicle binds UDP 127.0.0.1:P1 and sends to 127.0.0.1:P2, the runner listens
on `udpin:127.0.0.1:P2`. ArduPilot: the vehicle is a TCP server on 127.0.0.1:P, the runner connects
with `tcp:127.0.0.1:P`. The ground-station link (sim.gcs_link) is off unless `gcs_port` is given
(0: a free port), so that vehicles started here never share the SITL's fixed GCS ports.
"""

from __future__ import annotations

import collections
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from sim.parent_death import child_env

LOOPBACK = "127.0.0.1"
# what the vehicle says when it compiles its airframe kernel (sim.kernel.airframe.warm_up), and when
# it cannot (sim.vehicle.airframe_kind); a cold compile may take this much longer than a start
COMPILING = "compiling the vehicle's airframe kernel"
AIRFRAME_NOTE = "vehicle: the compiled airframe is not available"
COMPILE_GRACE_S = 120.0
ROOT = Path(__file__).resolve().parent.parent


class VehicleStartError(RuntimeError):
    """The vehicle process did not come up; the message has its last output lines, exit_code the
    process's (2: it refused its arguments or config; None: it did not exit)."""

    def __init__(self, message: str, exit_code: int | None = None):
        super().__init__(message)
        self.exit_code = exit_code


class OutputTee(threading.Thread):
    """The vehicle's stdout and stderr (one pipe), line by line: kept here (the last MAX_LINES) and
    copied to its log file, flushed per line. The parent reads the child's lines from here, not
    from the file, so that a log that cannot be written (a full disk: ENOSPC, a read-only file
    system) loses nothing it needs: the ready line, or the child's own reason for exiting. A write
    that fails stops the file only (`error` says why, once); the pipe is always drained, so that
    the child never blocks on its output."""

    MAX_LINES = 10_000

    def __init__(self, stream, path: Path | None):
        super().__init__(name="vehicle-output", daemon=True)
        self._stream, self.path = stream, path
        self._lines: collections.deque[str] = collections.deque(maxlen=self.MAX_LINES)
        self._lock = threading.Lock()
        self.error = ""  # why the log file stopped ("" while it is written)

    def run(self) -> None:
        fh = self._open()
        for raw in iter(self._stream.readline, b""):
            line = raw.decode(errors="replace")
            if fh is not None:  # first: a line seen here is in the file, or `error` says why not
                try:
                    fh.write(line)
                    fh.flush()
                except OSError as exc:
                    self._failed(fh, exc)
                    fh = None
            with self._lock:
                self._lines.append(line)
        if fh is not None:
            try:
                fh.close()
            except OSError as exc:
                self._failed(None, exc)

    def _open(self):
        if self.path is None:
            return None
        try:
            return open(self.path, "w")  # written line by line while the child runs, closed in run()
        except OSError as exc:
            self._failed(None, exc)
            return None

    def _failed(self, fh, exc: OSError) -> None:
        self.error = f"{self.path}: {exc.strerror or exc}"
        if fh is not None:
            try:
                fh.close()
            except OSError:
                pass
        return None

    def lines(self) -> list[str]:
        with self._lock:
            return [line.rstrip("\n") for line in self._lines]

    def text(self) -> str:
        with self._lock:
            return "".join(self._lines)


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


class SimVehicle:
    """`with SimVehicle(...) as v:` runs the vehicle; `v.connect` is the runner's connection string."""

    def __init__(  # noqa: PLR0913 (the keyword options of a harness)
        self,
        personality: str = "px4",
        config: str | Path | None = None,
        preset: str | None = None,
        spawn: str = "hover",
        lockstep: bool = True,
        speed_up: float = 1.0,
        signing_key_hex: str | None = None,
        log_path: str | Path | None = None,
        ready_timeout_s: float = 20.0,
        extra_args: list[str] | None = None,
        udp_target_port: int | None = None,
        gcs_port: int | None = None,
        airframe: str | None = None,
    ):
        self.personality = personality
        self.airframe = airframe  # --airframe (sim.airframe.AIRFRAMES); None: the vehicle's default
        self.config = config
        self.preset = preset
        self.spawn = spawn
        self.lockstep = lockstep
        self.speed_up = speed_up
        self.signing_key_hex = signing_key_hex
        self.log_path = Path(log_path) if log_path else None
        self.ready_timeout_s = ready_timeout_s
        self.extra_args = list(extra_args or [])
        self.udp_target_port = udp_target_port  # send to this port instead (a test's proxy)
        self.gcs_port = gcs_port  # the second link (sim.gcs_link): None none, 0 a free port
        self.gcs_connect = ""  # how a ground station connects to it (pymavlink), when served
        self.airframe_note = ""  # why the Python airframe flies instead of the compiled one ("": it does not)
        self.proc: subprocess.Popen | None = None
        self.ready_line = ""
        self.connect = ""
        self.vehicle_port = 0
        self.runner_port = 0
        self._tee: OutputTee | None = None

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    def args(self) -> list[str]:
        a = ["--personality", self.personality, "--spawn", self.spawn, "--status-interval", "0"]
        if self.config:  # absolute: the vehicle process runs in the repository's root, not our directory
            a += ["--config", str(Path(self.config).resolve())]
        if self.preset:
            a += ["--preset", self.preset]
        if self.lockstep:
            a.append("--lockstep")
        elif self.speed_up != 1.0:
            a += ["--speed-up", f"{self.speed_up:g}"]
        if self.signing_key_hex:
            a += ["--signing-key", self.signing_key_hex]
        if self.airframe:
            a += ["--airframe", self.airframe]
        if self.personality == "px4":
            self.vehicle_port = free_port()
            self.runner_port = self.udp_target_port or free_port()
            a += ["--udp-bind", f"{LOOPBACK}:{self.vehicle_port}", "--udp-target", f"{LOOPBACK}:{self.runner_port}"]
            self.connect = f"udpin:{LOOPBACK}:{self.runner_port}"
        else:
            self.vehicle_port = free_port(socket.SOCK_STREAM)
            a += ["--tcp", f"{LOOPBACK}:{self.vehicle_port}"]
            self.connect = f"tcp:{LOOPBACK}:{self.vehicle_port}"
        return a + self._gcs_args() + self.extra_args

    def _gcs_args(self) -> list[str]:
        """The second link on loopback: PX4 sends to UDP gcs_port from a free port of its own,
        ArduPilot serves TCP gcs_port; `gcs_connect` is the ground station's connection string."""
        if self.gcs_port is None:
            self.gcs_connect = ""
            return ["--no-gcs"]
        if self.personality == "px4":
            port = self.gcs_port or free_port()
            self.gcs_connect = f"udpin:{LOOPBACK}:{port}"
            return ["--gcs-port", str(port), "--gcs-bind", f"{LOOPBACK}:0"]
        port = self.gcs_port or free_port(socket.SOCK_STREAM)
        self.gcs_connect = f"tcp:{LOOPBACK}:{port}"
        return ["--gcs-port", str(port)]

    def start(self) -> SimVehicle:
        """Start the process and wait for its ready line (VehicleStartError if it does not come)."""
        return self.launch().wait_ready()

    def launch(self) -> SimVehicle:
        """Start the process, not waiting for it. Call it from the thread that lives as long as
        the vehicle should (the main thread): on Linux the child dies when the thread that started
        it ends (sim.parent_death), and on the death of this process in any case."""
        args = self.args()
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
        # it dies with us, SIGKILL included (sim.parent_death: PDEATHSIG and a watch on its parent)
        env = child_env(dict(os.environ, PYTHONUNBUFFERED="1"))
        # its own session: a Ctrl-C in the terminal reaches the runner only, which then commands
        # the vehicle's hold before we stop it by PID; its output through a pipe (OutputTee)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim", *args],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        self._tee = OutputTee(self.proc.stdout, self.log_path)
        self._tee.start()
        return self

    def wait_ready(self) -> SimVehicle:
        """Wait for the launched process's `vehicle ready:` line."""
        assert self.proc is not None and self._tee is not None, "launch() first"
        deadline = time.monotonic() + self.ready_timeout_s
        compiling = False
        while True:
            exited = self.proc.poll() is not None
            if exited:
                self._tee.join(timeout=2.0)  # every line it wrote before it exited
            for line in self._tee.lines():
                if line.startswith("vehicle: no gcs link:"):
                    self.gcs_connect = ""  # its port was busy: the vehicle serves without it
                if line.startswith(AIRFRAME_NOTE):
                    self.airframe_note = line.removeprefix("vehicle: ").strip()
                if line.startswith(COMPILING) and not compiling:
                    # a cold compile of the airframe kernel (once per machine): alive, give it time
                    compiling, deadline = True, deadline + COMPILE_GRACE_S
                if line.startswith("vehicle ready:"):
                    self.ready_line = line
                    return self
            if exited:
                self.stop()
                tail = " | ".join(self._tee.text().strip().splitlines()[-3:]) or "no output"
                code = self.proc.returncode
                raise VehicleStartError(f"simulated vehicle exited with code {code}: {tail}", code)
            if time.monotonic() > deadline:
                self.stop()
                raise VehicleStartError(f"simulated vehicle not ready within {self.ready_timeout_s:g} s")
            time.sleep(0.02)

    @property
    def log_error(self) -> str:
        """Why its log file stopped being written ("" while it is, or without one): its output is
        still read (output())."""
        return self._tee.error if self._tee is not None else ""

    def output(self) -> str:
        """Everything it wrote (its last OutputTee.MAX_LINES lines), whether or not the log could be."""
        return self._tee.text() if self._tee is not None else ""

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM to our child by PID, SIGKILL if it does not exit; returns its exit code."""
        p = self.proc
        code = None
        if p is not None:
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
                try:
                    p.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    try:
                        os.kill(p.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                    p.wait(timeout=timeout_s)
            code = p.returncode
        if self._tee is not None:
            self._tee.join(timeout=2.0)  # the pipe ends with the process
            if p is not None and p.stdout is not None and not self._tee.is_alive():
                p.stdout.close()
        return code

    def __enter__(self) -> SimVehicle:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
