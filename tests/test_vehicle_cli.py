"""`offboard vehicle` / `python -m sim`: the ready line, status lines, clean exit on SIGINT and
SIGTERM, one-line errors without a traceback."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from sim.testing import VehicleProcess, free_port, wait_heartbeat

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parent.parent


def test_px4_ready_line_status_lines_and_sigterm_exit_0():
    cport, vport = free_port(), free_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{cport}", source_system=255, dialect="ardupilotmega")
    try:
        args = [
            "--personality",
            "px4",
            "--lockstep",
            "--udp-bind",
            f"127.0.0.1:{vport}",
            "--udp-target",
            f"127.0.0.1:{cport}",
            "--status-interval",
            "0.2",
            "--sysid",
            "3",
        ]
        with VehicleProcess(args) as vp:
            assert vp.ready_line == f"vehicle ready: px4 udp 127.0.0.1:{vport} -> 127.0.0.1:{cport}, lockstep, sysid 3"
            hb = wait_heartbeat(conn, 5.0)
            assert hb.get_srcSystem() == 3
            line = vp.proc.stdout.readline()
            assert line.startswith("vehicle: t=") and "mode=AUTO.LOITER armed=no landed" in line
            code = vp.stop()
        assert code == 0
    finally:
        conn.close()


def test_ardupilot_default_is_a_tcp_server_and_sigint_exits_0():
    port = free_port(socket.SOCK_STREAM)
    with VehicleProcess(["--personality", "ardupilot", "--tcp", f"127.0.0.1:{port}", "--status-interval", "0"]) as vp:
        assert vp.ready_line == f"vehicle ready: ardupilot tcp 127.0.0.1:{port}, real time x1, sysid 1"
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega")
        try:
            hb = wait_heartbeat(conn, 5.0)
            assert hb.autopilot == 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
        finally:
            conn.close()
        vp.proc.send_signal(signal.SIGINT)
        assert vp.proc.wait(5) == 0
        assert "Traceback" not in vp.proc.stderr.read()


def run_cli(*args, timeout=20):
    # --no-gcs: `offboard vehicle` serves the SITLs' fixed ground-station ports by default; tests
    # take no fixed port (the second link has its own tests, on free ports)
    return subprocess.run(
        [sys.executable, "-m", "offboard_cli", "vehicle", "--no-gcs", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_offboard_vehicle_subcommand_errors_are_one_line():
    r = run_cli("--personality", "px4", "--signing-key", "abcd")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        "offboard vehicle: --signing-key must be 32 bytes (64 hex digits), got 2 bytes"
    ]
    r = run_cli("--personality", "px4", "--udp-bind", "nonsense")
    assert r.returncode == 2 and "expected HOST:PORT" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("--personality", "px4", "--config", "/nonexistent.toml")
    assert r.returncode == 2 and "config error" in r.stderr and "Traceback" not in r.stderr
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        r = run_cli("--personality", "ardupilot", "--tcp", f"127.0.0.1:{port}")
    assert r.returncode == 2 and "cannot open tcp 127.0.0.1" in r.stderr and "Traceback" not in r.stderr


def test_offboard_vehicle_subcommand_serves_with_signing():
    cport, vport = free_port(), free_port()
    key = bytes(range(32)).hex()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "offboard_cli",
            "vehicle",
            "--no-gcs",
            "--personality",
            "px4",
            "--signing-key",
            key,
            "--udp-bind",
            f"127.0.0.1:{vport}",
            "--udp-target",
            f"127.0.0.1:{cport}",
            "--status-interval",
            "0",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert (
            line.strip()
            == f"vehicle ready: px4 udp 127.0.0.1:{vport} -> 127.0.0.1:{cport}, real time x1, sysid 1, signed"
        )
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(5) == 0
        proc.stdout.close()
        proc.stderr.close()
