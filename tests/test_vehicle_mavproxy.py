"""MAVProxy, the ground station many ArduPilot users fly with, drives the ArduPilot personality:
parameter download, `param set`, `mode` (MAVProxy sends the SET_MODE message) and `arm throttle`.

MAVProxy pulls in OpenCV and VTK, so it is not in the `test` extra: install the `interop` extra
(`pip install -e '.[interop]'`) to run this; without it the test is skipped.
"""

import os
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offboard.link.modes import CopterMode
from sim.testing import VehicleThread, until

MAVPROXY = shutil.which("mavproxy.py") or shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
pytestmark = pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed (pip install -e '.[interop]')")


class MavProxy:
    """mavproxy.py as a subprocess fed commands on stdin; stopped by its own PID."""

    def __init__(self, master: str, state_dir):
        assert MAVPROXY is not None
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master={master}", "--default-modules=mode,arm,param", f"--state-basedir={state_dir}"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            env={**os.environ, "MAVLINK20": "1"},
        )
        assert self.proc.stdout is not None and self.proc.stdin is not None
        self.stdout, self.stdin = self.proc.stdout, self.proc.stdin
        self.lines: list[str] = []

    def wait_for(self, text: str, timeout_s: float = 20.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            ready, _, _ = select.select([self.stdout], [], [], 0.2)
            if ready:
                line = self.stdout.readline()
                self.lines.append(line)
                if text in line:
                    return True
        return False

    def send(self, command: str) -> None:
        self.stdin.write(command + "\n")
        self.stdin.flush()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


@pytest.mark.timeout(90)
def test_mavproxy_downloads_params_sets_guid_options_changes_mode_and_arms(tmp_path):
    with VehicleThread("ardupilot", connect=False) as vt:
        mp = MavProxy(f"tcp:127.0.0.1:{vt.port}", tmp_path)
        try:
            n = len(vt.vehicle.params)
            assert mp.wait_for(f"Received {n} parameters"), "".join(mp.lines)
            assert vt.vehicle.custom_mode == CopterMode.STABILIZE
            mp.send("param set GUID_OPTIONS 8")
            assert until(lambda: vt.vehicle.params.get("GUID_OPTIONS") == 8, 5.0)
            mp.send("mode GUIDED_NOGPS")
            assert until(lambda: vt.vehicle.custom_mode == CopterMode.GUIDED_NOGPS, 5.0)
            mp.send("arm throttle")
            assert until(lambda: vt.vehicle.armed, 5.0)
            mp.send("mode LAND")
            assert until(lambda: vt.vehicle.custom_mode == CopterMode.LAND, 5.0)
        finally:
            mp.stop()
