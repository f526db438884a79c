"""`offboard fly` and `offboard sim` as a user runs them: --help, wrong arguments, an unreachable
address (one line, non-zero code, no traceback), Ctrl-C / SIGTERM in flight, and the main job:
`offboard sim` (lockstep) matching the in-process study within 1 cm per axis in <= 10 s of flight."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from runner_support import wait_until, write_config

from sim.vehicle_process import SimVehicle, free_port

pytestmark = pytest.mark.timeout(120)


def offboard(*args, cwd=None, timeout=90):
    return subprocess.run(
        [sys.executable, "-m", "offboard_cli", *args], capture_output=True, text=True, cwd=cwd, timeout=timeout
    )


def assert_one_line_error(proc, code, *words):
    assert proc.returncode == code, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    last = proc.stderr.strip().splitlines()[-1]
    for w in words:
        assert w in last, last
    return last


@pytest.mark.parametrize(
    "command, words",
    [
        (
            "fly",
            [
                "--connect",
                "--autopilot",
                "--rate",
                "--duration",
                "--log-dir",
                "--json",
                "--signing-key",
                "udpin:0.0.0.0:14540",
                "udp://:14540",
                "tcp:127.0.0.1:5760",
                "serial:///dev/ttyACM0:57600",
            ],
        ),
        ("sim", ["--personality", "--lockstep", "--realtime", "--log-dir", "--json", "--preset", "--config"]),
    ],
)
def test_help(command, words):
    proc = offboard(command, "--help")
    assert proc.returncode == 0
    for w in words:
        assert w in proc.stdout


@pytest.mark.parametrize(
    "args, code, words",
    [
        (["fly"], 2, ["--connect", "required"]),
        (["fly", "--connect", "udpin:0.0.0.0:14540", "--bogus"], 2, ["unrecognized arguments: --bogus"]),
        (["fly", "--connect", "localhost:5760"], 2, ["offboard fly: --connect:", "not a connection string"]),
        (["fly", "--connect", "udpin:0.0.0.0:14540", "--signing-key", "abc"], 2, ["--signing-key", "64 hex"]),
        (["fly", "--connect", "udpin:0.0.0.0:14540", "--rate", "500"], 2, ["config error", "50..250 Hz"]),
        (["fly", "--connect", "udpin:0.0.0.0:14540", "--duration", "-3"], 2, ["--duration must be positive"]),
        (["fly", "--connect", "udpin:0.0.0.0:14540", "--config", "nope.toml"], 2, ["nope.toml: no such config file"]),
        (["fly", "--connect", "udpin:0.0.0.0:14540", "--preset", "nope"], 2, ["no preset 'nope'"]),
        (["sim", "--lockstep", "--realtime"], 2, ["not allowed with argument"]),
        (["sim", "--personality", "inav"], 2, ["invalid choice: 'inav'"]),
    ],
)
def test_wrong_arguments(args, code, words, tmp_path):
    proc = offboard(*args, cwd=tmp_path)
    assert_one_line_error(proc, code, *words)
    assert not (tmp_path / "runs").exists()


def test_unreachable_tcp_endpoint(tmp_path):
    cfg = write_config(tmp_path / "c.toml", runner={"connect_timeout_s": 1.0})
    port = free_port(socket.SOCK_STREAM)
    t0 = time.monotonic()
    proc = offboard("fly", "--connect", f"tcp:127.0.0.1:{port}", "--config", str(cfg), cwd=tmp_path)
    assert time.monotonic() - t0 < 20
    last = assert_one_line_error(proc, 3, f"cannot open tcp:127.0.0.1:{port}: connection refused")
    assert last.startswith("offboard fly: ")
    assert not (tmp_path / "runs").exists()  # nothing to keep from a wrong address


def test_silent_udp_endpoint(tmp_path):
    cfg = write_config(tmp_path / "c.toml", runner={"connect_timeout_s": 1.0})
    port = free_port()
    proc = offboard("fly", "--connect", f"udp://127.0.0.1:{port}", "--config", str(cfg), cwd=tmp_path)
    assert_one_line_error(proc, 3, f"no heartbeat from udp://127.0.0.1:{port} within 1 s")


def test_main_job_offboard_sim_matches_the_in_process_study(tmp_path):
    """The acceptance: `offboard sim` with no options (paper scenario, best, PX4, lockstep)."""
    proc = offboard("sim", "--json", "out.json", cwd=tmp_path, timeout=110)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    out = proc.stdout
    assert "flight: completed" in out and "in-process" in out and "logs:" in out and "plots:" in out
    doc = json.loads((tmp_path / "out.json").read_text())
    assert doc["outcome"] == "completed" and doc["autopilot"] == "PX4" and doc["pacing"] == "lockstep"
    assert doc["preset"] == "best" and doc["scenario_cycles"] == 5001
    flight, ref = doc["metrics"], doc["in_process"]
    assert set(flight) == set(ref)  # the keys of offboard compare --json
    assert doc["runs"]["flight"]["max_abs_position_m"] == flight["max_abs_position_m"]
    for key in ("steady_state_error_m", "max_abs_position_m"):
        for axis in range(3):
            assert abs(flight[key][axis] - ref[key][axis]) < 0.01, (key, axis, flight[key], ref[key])
    assert abs(flight["rms_position_error_m"] - ref["rms_position_error_m"]) < 0.01
    assert flight["bound_violation"] is False and ref["bound_violation"] is False
    # lockstep, not real time: every state is the vehicle's answer to our last setpoint, so none has
    # aged on the vehicle's clock (the speed itself is benchmarks/bench_lockstep.py's, not a test's)
    t = doc["timing"]
    assert t["cycles"] == 5000 and 0.0 < t["compute_s"]["mean"] < t["compute_s"]["max"]
    # records
    log_dir = tmp_path / Path(doc["files"]["csv"]).parent  # relative to where it ran: runs/<time>-best
    assert log_dir.parent == tmp_path / "runs" and log_dir.name.endswith("-best")
    for name in ("flight.tlog", "flight.csv", "summary.json", "vehicle.log"):
        assert (log_dir / name).stat().st_size > 0
    rows = np.genfromtxt(log_dir / "flight.csv", delimiter=",", names=True)
    scenario = rows[rows["t"] >= 0.0]
    assert len(scenario) == 5001 and (scenario["age_s"] == 0.0).all()
    assert len(doc["files"]["plots"]) == 6 and all((tmp_path / p).exists() for p in doc["files"]["plots"])
    header = (log_dir / "flight.csv").read_text().splitlines()[0].split(",")
    for col in ("t", "x", "x_d", "U1", "d_hat_p_x", "q_ned_frd_w", "thrust_norm", "rate_frd_z", "age_position_s"):
        assert col in header
    # the vehicle process is gone (stopped by its PID)
    pid = doc["vehicle"]["pid"]
    assert wait_until(lambda: not _alive(pid), 5.0)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie of an exited child counts as gone
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize(
    "personality, sig, code, hold",
    [
        ("px4", signal.SIGINT, 130, "AUTO.LOITER"),
        ("ardupilot", signal.SIGTERM, 143, "GUIDED"),
    ],
)
def test_interrupt_in_flight_commands_hold(tmp_path, personality, sig, code, hold):
    cfg = write_config(tmp_path / "c.toml", runner={"end_action": "hold"})
    with SimVehicle(personality, cfg, "best", spawn="hover", lockstep=False) as v:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "offboard_cli",
                "fly",
                "--connect",
                v.connect,
                "--config",
                str(cfg),
                "--log-dir",
                str(tmp_path / "log"),
                "--no-report",  # the page is test_report's; here the hold and the records
            ],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
        reader.start()
        try:
            assert wait_until(lambda: any("scenario" in ln and "started" in ln for ln in lines), 30.0), lines
            time.sleep(1.0)
            proc.send_signal(sig)
            proc.wait(timeout=60)  # a hang guard: the hold is confirmed and the records written (~3 s alone)
        finally:
            if proc.poll() is None:
                proc.kill()
        reader.join(timeout=5)
    assert proc.returncode == code, lines[-5:]
    text = "".join(lines)
    assert "Traceback" not in text
    assert lines[-1].startswith("offboard fly: failsafe: interrupted: ")
    assert hold in lines[-1]
    doc = json.loads((tmp_path / "log" / "summary.json").read_text())
    f = doc["failsafe"]
    assert (
        f["fault"] == "interrupted" and f["latency_s"] < 0.5
    )  # taken in the detecting cycle and f["confirmed"] is True
    assert doc["outcome"] == "interrupted" and doc["exit_code"] == code


@pytest.mark.slow
def test_offboard_sim_realtime(tmp_path):
    proc = offboard("sim", "--realtime", "--json", "rt.json", cwd=tmp_path, timeout=200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((tmp_path / "rt.json").read_text())
    flight, ref = doc["metrics"], doc["in_process"]
    assert doc["pacing"] == "realtime" and not flight["bound_violation"]
    for axis in range(3):
        assert abs(flight["max_abs_position_m"][axis] - ref["max_abs_position_m"][axis]) < 0.01


@pytest.mark.slow
def test_offboard_sim_ardupilot(tmp_path):
    proc = offboard("sim", "--personality", "ardupilot", "--json", "ap.json", cwd=tmp_path, timeout=110)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((tmp_path / "ap.json").read_text())
    assert doc["autopilot"] == "ArduPilot"
    for key in ("steady_state_error_m", "max_abs_position_m"):
        for axis in range(3):
            assert abs(doc["metrics"][key][axis] - doc["in_process"][key][axis]) < 0.01


def test_main_job_with_the_papers_gains_reports_the_bound_violation_it_stopped_on(tmp_path):
    """paper-1khz: the slow attitude loop lets x reach its bound; the runner's failsafe stops the
    flight, and the record keeps that state, so the summary reports the violation as the in-process
    study does (not 'no violation' from the last commanded state)."""
    proc = offboard("sim", "--preset", "paper-1khz", "--json", "out.json", "--quiet", cwd=tmp_path, timeout=110)
    assert proc.returncode == 5, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert "out of bounds" in proc.stderr.strip().splitlines()[-1]
    doc = json.loads((tmp_path / "out.json").read_text())
    run = doc["runs"]["flight"]
    assert run["diverged"] and run["bound_violation"] and doc["in_process"]["bound_violation"]
    assert max(run["max_abs_position_m"]) >= 2.2
