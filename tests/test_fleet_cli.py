"""`offboard sim --vehicles 3` and `offboard fleet` over MAVLink in loopback: three simulated
vehicle processes (free ports) flown at once in lockstep through a crossing, every process stopped
by its PID; a vehicle killed in flight makes the other hold; the fleet's CLI refusals."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from runner_support import write_config

from offboard.config import loading as config_mod
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.link.endpoint import parse_endpoint

pytestmark = pytest.mark.timeout(120)
FLEET = DEFAULT_CONFIG.parent / "fleet.toml"
PERIOD_S = 4 * math.pi  # the circles' period (omega 0.5 rad/s)


def offboard(*args, timeout=90):
    return subprocess.run(
        [sys.executable, "-m", "offboard_cli", *args], capture_output=True, text=True, timeout=timeout
    )


def short_fleet(tmp_path: Path, duration_s: float = 4.0, meet_s: float = 3.5) -> Path:
    """configs/fleet.toml, shorter, its references meeting at meet_s (after the start's transient)."""
    cfg = config_mod.load(FLEET)
    shift = 6.0 - meet_s
    offsets = [(t - shift) % PERIOD_S for t in cfg.tables["fleet"]["time_offsets_s"]]
    return write_config(
        tmp_path / "fleet-short.toml", FLEET, scenario={"duration_s": duration_s}, fleet={"time_offsets_s": offsets}
    )


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_sim_three_vehicles_cross_in_lockstep(tmp_path):
    log_dir = tmp_path / "run"
    cfg = short_fleet(tmp_path)  # (its report.html: tests/test_report.py)
    proc = offboard(
        "sim", "--vehicles", "3", "--free-ports", "--no-report", "--config", str(cfg), "--log-dir", str(log_dir)
    )
    assert proc.returncode == 0, (proc.stdout, proc.stderr[-2000:])
    summary = json.loads((log_dir / "fleet.json").read_text())
    assert [v["outcome"] for v in summary["vehicles"]] == ["completed"] * 3
    assert [v["bound_violations"] for v in summary["vehicles"]] == [0, 0, 0]
    assert all(v["scenario_rows"] >= 390 for v in summary["vehicles"])  # 4 s at 100 Hz each
    sep = summary["separation"]
    assert sep["separation_violations"] == 0 and sep["samples"] >= 1150
    assert 0.5 < sep["min_separation_m"] < 0.5 + 0.05 + 0.7  # kept, and by the barrier (inside its zone)
    assert 0.5 < sep["aligned_min_true_m"] < 0.5 + 0.05 + 0.7  # the simulator's truth, same instants
    assert abs(sep["aligned_min_true_m"] - sep["min_separation_m"]) < 0.05
    assert summary["halted"] is None and summary["lockstep_waits_timed_out"] == 0
    assert summary["scenario_start_spread_s"] < 0.5  # gathered: they started streaming together
    with open(log_dir / "fleet.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["vehicle"] for r in rows} == {"0", "1", "2"}
    assert (log_dir / "fleet.png").stat().st_size > 20_000
    for i in range(3):
        assert (log_dir / f"vehicle-{i}" / "flight.tlog").stat().st_size > 0
    for v in summary["sim_vehicles"]:  # every vehicle process stopped by its PID
        assert _gone(v["pid"])
    assert "separation: min" in proc.stdout and "Traceback" not in proc.stderr


@pytest.mark.slow  # ~8 s: the killed vehicle's runner waits out its hold's confirmation (the fast path: below)
def test_a_vehicle_killed_in_flight_makes_the_other_hold(tmp_path):
    from offboard.runner import Fault, Pacing
    from offboard_cli.fleet import fleet_configs_of, fly_fleet, settings_of
    from offboard_cli.sim_fleet import FleetVehicle, _start_all

    cfg_path = short_fleet(tmp_path, duration_s=10.0, meet_s=8.0)
    log_dir = tmp_path / "run"
    vehicles = [
        FleetVehicle(i, False, personality="px4", config=cfg_path, spawn="hover", lockstep=True) for i in range(2)
    ]
    killed: list[float] = []

    def kill_vehicle_1_in_flight():
        csv_path = log_dir / "vehicle-1" / "flight.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if csv_path.exists() and csv_path.stat().st_size > 30_000:  # a few hundred rows flown
                os.kill(vehicles[1].pid, signal.SIGKILL)
                killed.append(time.monotonic())
                return
            time.sleep(0.01)

    try:
        _start_all(vehicles, quiet=True)
        args = type("A", (), {"config": [str(cfg_path)], "preset": None})()
        configs = fleet_configs_of(args, 2)
        killer = threading.Thread(target=kill_vehicle_1_in_flight, daemon=True)
        killer.start()
        endpoints = [parse_endpoint(v.connect) for v in vehicles]
        flown = fly_fleet(configs, settings_of(configs, Pacing.LOCKSTEP), endpoints, str(log_dir), None, "test", True)
    finally:
        for v in vehicles:
            v.stop()
    assert killed, "vehicle 1 was never seen flying"
    r0, r1 = flown.results
    assert r1.fault.fault in (Fault.STALE_TELEMETRY, Fault.LOST_HEARTBEAT)  # its own failsafe
    assert r0.fault.fault is Fault.FLEET and "vehicle 1" in r0.fault.detail  # the other one's
    assert "sent AUTO.LOITER" in r0.fault.action and r0.fault.confirmed  # held, confirmed by the vehicle
    assert r0.fault.phase == "scenario"
    assert flown.exit_code == 5 and "the other vehicles held" in flown.reason
    summary = json.loads((log_dir / "fleet.json").read_text())
    assert summary["halted"].startswith(f"vehicle 1: {r1.fault.fault.value} during scenario")
    assert all(_gone(v.pid) for v in vehicles)


def test_a_peer_fault_makes_a_flying_vehicle_hold_even_with_failsafe_land(tmp_path):
    """The runner's side of a fleet fault (fast): Runner.peer_fault reports another vehicle's
    failure in flight; this vehicle takes the hold (not its failsafe_action land), confirmed."""
    from offboard.link.link import Link
    from offboard.runner import Fault, Outcome, Pacing, Phase, Runner, RunnerSettings
    from sim.vehicle_process import SimVehicle

    cfg_path = write_config(tmp_path / "f.toml", runner={"failsafe_action": "land", "end_action": "hold"})
    cfg = config_mod.load(cfg_path, "best")
    holder: list = []

    def peer_fault():
        r = holder[0]
        return "vehicle 1: out_of_bounds during scenario" if r.phase is Phase.SCENARIO and len(r.rows) > 50 else None

    with SimVehicle("px4", cfg_path, "best", spawn="hover", lockstep=True) as vehicle:
        link = Link(parse_endpoint(vehicle.connect))
        settings = RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=5.0)
        runner = Runner(cfg, settings, link, handle_signals=False, peer_fault=peer_fault)
        holder.append(runner)
        try:
            result = runner.run()
        finally:
            link.close()
    assert result.outcome is Outcome.FAILSAFE and result.exit_code == 5
    f = result.fault
    assert f.fault is Fault.FLEET and f.detail == "vehicle 1: out_of_bounds during scenario"
    assert "sent AUTO.LOITER" in f.action and f.confirmed and f.latency_s < 0.01
    assert 50 < len(result.rows) < 60  # held in the cycle after the peer's fault was reported


def test_a_failsafe_event_halts_the_board():
    from offboard.fleet.formation import FleetBoard
    from offboard.runner import Event
    from offboard.runner.fleet import FleetDisplay

    board = FleetBoard(2, lockstep=False)
    d = FleetDisplay(board, 1, quiet=True)
    d.event(Event(1.0, "fly", "flight started"))
    assert board.halted is None
    d.event(Event(2.0, "failsafe", "stale_telemetry during scenario: ..."))
    assert board.halted == "vehicle 1: stale_telemetry during scenario: ..."


def test_sitl_port_conventions():
    from offboard_cli.fleet import sitl_endpoints

    px4 = sitl_endpoints("udpin:0.0.0.0:14540", 3)
    assert [e.port for e in px4] == [14540, 14541, 14542] and px4[2].text == "udpin:0.0.0.0:14542"
    ardu = sitl_endpoints("tcp:127.0.0.1:5760", 3)
    assert [e.port for e in ardu] == [5760, 5770, 5780]


@pytest.mark.parametrize(
    ("args", "words"),
    [
        ([], "give --connect URL per vehicle, or --vehicles N and --base-connect URL"),
        (["--connect", "udpin:0.0.0.0:14540"], "a fleet has 2 to 16 vehicles, got 1"),
        (["--vehicles", "2", "--base-connect", "serial:/dev/ttyACM0:57600"], "a serial port has no instance"),
        (["--vehicles", "3", "--base-connect", "udpin:0.0.0.0:65535"], "beyond 65535"),
        (["--connect", "udpin:0.0.0.0:14540", "--vehicles", "2"], "not both"),
        (["--connect", "bogus://x", "--connect", "udpin:0.0.0.0:14541"], "--connect"),
        (["--vehicles", "2", "--base-connect", "udpin:0.0.0.0:14540", "--config", str(FLEET)] * 1
         + ["--config", str(FLEET), "--config", str(FLEET)], "3 configs for 2 vehicles"),
    ],
)  # fmt: skip
def test_fleet_refusals_are_one_line(args, words, capsys):
    from offboard_cli import main

    assert main(["fleet", *args]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and words in err.strip().splitlines()[-1]


def test_sim_vehicles_refuses_one_vehicle_before_starting_any(tmp_path, capsys):
    from offboard_cli import main

    assert main(["sim", "--vehicles", "1", "--free-ports", "--log-dir", str(tmp_path / "x")]) == 2
    assert "a fleet has 2 to 16 vehicles" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow  # ~6 s
def test_sigint_holds_every_vehicle_and_stops_every_process(tmp_path):
    log_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "offboard_cli", "sim", "--vehicles", "3", "--free-ports", "--log-dir", str(log_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    csv_path = log_dir / "vehicle-2" / "flight.csv"
    while time.monotonic() < deadline and not (csv_path.exists() and csv_path.stat().st_size > 30_000):
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert err.strip().splitlines()[-1] == "offboard sim: interrupted (SIGINT): every vehicle told to hold"
    summary = json.loads((log_dir / "fleet.json").read_text())
    for v in summary["vehicles"]:
        assert v["failsafe"]["fault"] == "fleet" and v["failsafe"]["detail"] == "SIGINT received"
        assert "sent AUTO.LOITER" in v["failsafe"]["action"] and v["failsafe"]["confirmed"]
    assert all(_gone(v["pid"]) for v in summary["sim_vehicles"])


def test_a_vehicle_that_fails_to_start_stops_the_started_ones(tmp_path, monkeypatch, capsys):
    from offboard_cli import main, sim_fleet
    from sim.vehicle_process import VehicleStartError

    launched: list = []
    real_launch, real_wait = sim_fleet.FleetVehicle.launch, sim_fleet.FleetVehicle.wait_ready

    def launch(self):  # every process is started first (from the main thread), then waited for
        launched.append(real_launch(self))
        return self

    def wait_ready(self):
        if self.instance == 1:
            raise VehicleStartError("simulated vehicle exited with code 3: port taken", 3)
        return real_wait(self)

    monkeypatch.setattr(sim_fleet.FleetVehicle, "launch", launch)
    monkeypatch.setattr(sim_fleet.FleetVehicle, "wait_ready", wait_ready)
    code = main(["sim", "--vehicles", "3", "--free-ports", "--log-dir", str(tmp_path / "run"), "--quiet"])
    assert code == 3 and "vehicle 1: simulated vehicle exited with code 3" in capsys.readouterr().err
    assert len(launched) == 3 and all(_gone(v.pid) for v in launched)  # all stopped by their PIDs
