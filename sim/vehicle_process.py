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

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import TextIO

from sim.parent_death import child_env

LOOPBACK = "127.0.0.1"
ROOT = Path(__file__).resolve().parent.parent


class VehicleStartError(RuntimeError):
    """The vehicle process did not come up; the message has its last output lines, exit_code the
    process's (2: it refused its arguments or config; None: it did not exit)."""

    def __init__(self, message: str, exit_code: int | None = None):
        super().__init__(message)
        self.exit_code = exit_code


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
    ):
        self.personality = personality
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
        self.proc: subprocess.Popen | None = None
        self.ready_line = ""
        self.connect = ""
        self.vehicle_port = 0
        self.runner_port = 0
        self._log_fh: TextIO | None = None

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
            out_path = self.log_path
        else:
            import tempfile

            fd, name = tempfile.mkstemp(prefix="offboard-vehicle-", suffix=".log")
            os.close(fd)
            out_path = Path(name)
            self._tmp_log = out_path
        self._out_path = out_path
        self._log_fh = open(out_path, "w")  # noqa: SIM115 (open while the process runs; closed in stop())
        # it dies with us, SIGKILL included (sim.parent_death: PDEATHSIG and a watch on its parent)
        env = child_env(dict(os.environ, PYTHONUNBUFFERED="1"))
        # its own session: a Ctrl-C in the terminal reaches the runner only, which then commands
        # the vehicle's hold before we stop it by PID
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim", *args],
            cwd=ROOT,
            stdout=self._log_fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        return self

    def wait_ready(self) -> SimVehicle:
        """Wait for the launched process's `vehicle ready:` line."""
        assert self.proc is not None, "launch() first"
        out_path = self._out_path
        deadline = time.monotonic() + self.ready_timeout_s
        while True:
            text = out_path.read_text(errors="replace")
            for line in text.splitlines():
                if line.startswith("vehicle: no gcs link:"):
                    self.gcs_connect = ""  # its port was busy: the vehicle serves without it
                if line.startswith("vehicle ready:"):
                    self.ready_line = line
                    return self
            if self.proc.poll() is not None:
                self.stop()
                tail = " | ".join(text.strip().splitlines()[-3:]) or "no output"
                code = self.proc.returncode
                raise VehicleStartError(f"simulated vehicle exited with code {code}: {tail}", code)
            if time.monotonic() > deadline:
                self.stop()
                raise VehicleStartError(f"simulated vehicle not ready within {self.ready_timeout_s:g} s")
            time.sleep(0.02)

    def output(self) -> str:
        try:
            return self._out_path.read_text(errors="replace")
        except (AttributeError, OSError):
            return ""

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
        if self._log_fh is not None:
            self._log_fh.close()
            self._log_fh = None
        return code

    def __enter__(self) -> SimVehicle:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
