"""A fleet started on the ground: each landed vehicle takes off from its formation place (the
origin rule of offboard.runner.plan.landed_origin, kept by the re-anchoring at arming and by the
resets in flight), the vehicles' HOME_POSITIONs checked against the formation before anything
is armed (offboard.fleet.ground); in loopback two simulated PX4 vehicles spawned on the ground
at their places take off, fly and land, and two standing where the formation does not say are
refused before arming."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from runner_support import write_config

from offboard.config import loading as config_mod
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.conversions import frames
from offboard.fleet.formation import FleetBoard, fleet_configs, separation_params, takeoff_place
from offboard.fleet.ground import (
    GroundPlace,
    check_ground_places,
    measured_offset_enu_m,
    place_tolerance_m,
    takeoff_geodetic,
)
from offboard.link.autopilot import PX4
from offboard.link.modes import PX4_HOLD
from offboard.link.telemetry import AttitudeSample, PositionSample, VehicleState
from offboard.runner import RunnerSettings, VehicleAtStart, make_plan
from offboard.runner.journal import Journal
from offboard.runner.phases import Phase
from offboard.runner.readiness import Anchoring

FLEET = DEFAULT_CONFIG.parent / "fleet.toml"
CFG = config_mod.load(FLEET)
SEP = separation_params(CFG, 0.2)  # fleet.toml: min_separation_m 0.5, margin_m 0.05
HOME = (47.397742, 8.545594, 488.0)
LANDED = {"armed": False, "custom_mode": PX4_HOLD, "landed_state": mav.MAV_LANDED_STATE_ON_GROUND}


def at(east_m: float, north_m: float) -> tuple[float, float, float]:
    """The geodetic point east_m, north_m from HOME."""
    return frames.geodetic_from_ned((north_m, east_m, 0.0), *HOME)


# ---- the origin rule ----------------------------------------------------------------------------


def test_a_landed_vehicle_stands_at_its_place_in_the_scenario_frame():
    s = RunnerSettings.from_config(CFG, takeoff_place_enu_m=(-0.866025, -0.5))
    v = VehicleAtStart((3.0, 4.0, -0.2), 0.0, **LANDED)
    init = (-0.866025, -0.5, 0.0)  # vehicle 1 of fleet.toml: its initial position moved by its offset
    cfg = replace(CFG, initial_position_enu_m=init)
    plan = make_plan(cfg, s, PX4, v)
    # origin = take-off point - (place x, place y, 0) + origin_altitude_m (2.5 m) up
    assert plan.origin_enu_m == pytest.approx((3.866025, 4.5, 2.3))
    assert plan.start_scenario_enu_m == pytest.approx((-0.866025, -0.5, -2.5))  # at its place, on the ground
    assert plan.start_error_m == pytest.approx(2.5)  # straight up to its initial position
    assert plan.transfer is not None
    assert plan.transfer.reference.sample(plan.transfer.duration_s).pos_enu_m == pytest.approx(init)
    assert "standing at the scenario frame's (-0.87, -0.50) m" in plan.origin_note


def test_one_vehicle_stands_at_the_origin_as_before():
    s = RunnerSettings.from_config(CFG)
    assert s.takeoff_place_enu_m == (0.0, 0.0)
    plan = make_plan(CFG, s, PX4, VehicleAtStart((3.0, 4.0, -0.2), 0.0, **LANDED))
    assert plan.origin_enu_m == pytest.approx((3.0, 4.0, 2.3))
    assert plan.origin_note == "landed: take-off point ENU (3.00, 4.00, -0.20) m + 2.5 m"


def test_an_airborne_vehicle_ignores_the_place():
    s = RunnerSettings.from_config(CFG, takeoff_place_enu_m=(5.0, 5.0))
    v = VehicleAtStart((1.0, 2.0, 3.0), 0.0, True, PX4_HOLD, mav.MAV_LANDED_STATE_IN_AIR)
    assert make_plan(CFG, s, PX4, v).origin_enu_m == (1.0, 2.0, 3.0)  # at its initial position (0, 0, 0)


def _state(pos):
    return VehicleState(
        PositionSample(1.0, 1.0, pos, (0.0, 0.0, 0.0)), AttitudeSample(1.0, 1.0, (1.0,) * 9, (0.0,) * 3)
    )


def test_the_take_off_point_re_taken_at_arming_and_a_reset_in_flight_keep_the_place():
    s = RunnerSettings.from_config(CFG, takeoff_place_enu_m=(0.0, 1.0))
    start = VehicleAtStart((0.0, 0.0, 0.0), 0.0, **LANDED)
    link = SimpleNamespace(
        health=SimpleNamespace(resets=[]),
        telemetry=SimpleNamespace(status=SimpleNamespace(landed_state=mav.MAV_LANDED_STATE_ON_GROUND)),
    )
    a = Anchoring(CFG, s, PX4, start, link)  # type: ignore[arg-type]
    plan = make_plan(CFG, s, PX4, start)
    journal = Journal(time.monotonic)
    armed_plan, fault = a.check(Phase.ENGAGE, _state((0.2, 0.1, -0.05)), True, journal, plan)
    assert fault is None and armed_plan is not None
    assert armed_plan.origin_enu_m == pytest.approx((0.2, -0.9, 2.45))  # the new take-off point, same place
    assert armed_plan.start_scenario_enu_m == pytest.approx((0.0, 1.0, -2.5))
    moved = armed_plan.shifted((0.01, -0.02, 0.0), 0.0)  # a reset in flight moves the whole frame
    assert moved.origin_enu_m == pytest.approx((0.21, -0.92, 2.45))


def test_the_fleet_gives_each_vehicle_its_offset_as_its_place():
    from offboard_cli.fleet import settings_of

    configs = fleet_configs([CFG], 3)
    places = [s.takeoff_place_enu_m for s in settings_of(configs, RunnerSettings.from_config(CFG).pacing)]
    assert places == [pytest.approx(o[:2]) for o in CFG.tables["fleet"]["offsets_m"]]
    assert takeoff_place(configs[2], 2) == pytest.approx((0.866025, -0.5))


# ---- the check of the places ----------------------------------------------------------------------


def test_the_take_off_point_in_lat_lon_through_home():
    home = (*at(0.0, 0.0), 1.0, 2.0, -0.1)  # HOME_POSITION: global, and local NED x, y, z
    g = takeoff_geodetic((2.0 + 3.0, 1.0, 0.1), home)  # ENU: 3 m east of home
    assert g is not None
    assert measured_offset_enu_m(at(0.0, 0.0), g) == pytest.approx((3.0, 0.0), abs=1e-6)
    assert takeoff_geodetic((0.0, 0.0, 0.0), None) is None


def test_places_that_agree_pass_with_a_note_of_each_pair():
    places = {0: GroundPlace((0.0, 1.0), at(0.0, 1.0)), 1: GroundPlace((-0.866, -0.5), at(-0.8, -0.55))}
    refusal, notes = check_ground_places(places, SEP)
    assert refusal is None
    assert notes == ["vehicles 0 -> 1: measured (east, north) (-0.80, -1.55) m, formation (-0.87, -1.50) m"]
    assert place_tolerance_m(SEP) == 0.25


def test_places_that_disagree_are_refused_naming_the_vehicles_and_both_offsets():
    places = {0: GroundPlace((0.0, 1.0), at(0.0, 0.0)), 1: GroundPlace((-0.866, -0.5), at(0.0, 0.0))}
    refusal, _notes = check_ground_places(places, SEP)
    assert refusal == (
        "vehicles 0 and 1 do not stand where the formation says: vehicle 1 is (+0.00, +0.00) m (east, north) "
        "from vehicle 0 by their HOME_POSITIONs, the formation's offsets say (-0.87, -1.50) m: 1.73 m off, more "
        "than 0.25 m (half fleet.min_separation_m); place them at their formation places or set "
        "fleet.offsets_m to where they stand"
    )
    just = {0: GroundPlace((0.0, 0.0), at(0.0, 0.0)), 1: GroundPlace((2.0, 0.0), at(2.26, 0.0))}
    assert "0.26 m off" in (check_ground_places(just, SEP)[0] or "")
    assert check_ground_places({**just, 1: GroundPlace((2.0, 0.0), at(2.24, 0.0))}, SEP)[0] is None


def test_places_too_close_are_refused():
    stacked = {0: GroundPlace((0.0, 0.0), at(0.0, 0.0)), 1: GroundPlace((0.3, 0.0), at(0.3, 0.0))}
    refusal, _ = check_ground_places(stacked, SEP)
    assert refusal is not None and refusal.startswith("vehicles 0 and 1 start on the ground and their formation")
    assert "0.30 m apart, inside fleet.min_separation_m 0.5 m + margin_m 0.05 m" in refusal
    near = {0: GroundPlace((0.0, 0.0), at(0.0, 0.0)), 1: GroundPlace((0.7, 0.0), at(0.5, 0.0))}  # 0.2 m off
    refusal, _ = check_ground_places(near, SEP)
    assert (
        refusal
        == "vehicles 0 and 1 stand 0.50 m apart on the ground, inside fleet.min_separation_m 0.5 m + margin_m 0.05 m"
    )


def test_a_vehicle_without_home_is_noted_not_checked():
    places = {0: GroundPlace((0.0, 1.0), None), 1: GroundPlace((-0.866, -0.5), at(5.0, 5.0))}
    assert check_ground_places(places, SEP) == (
        None,
        ["vehicle 0: no HOME_POSITION: its place on the ground is not checked"],
    )


def test_the_board_judges_the_places_once_for_every_vehicle():
    board = FleetBoard(2, lockstep=False)
    assert not board.gather(0, lambda: None, 0.0, GroundPlace((0.0, 1.0), at(0.0, 0.0)))  # alone: times out
    assert board.gather(1, lambda: None, 1.0, GroundPlace((-0.866, -0.5), at(0.0, 0.0)))
    first = board.ground_refusal(SEP)
    assert first is not None and first.startswith("vehicles 0 and 1 do not stand where")
    assert board.ground_refusal(SEP) is first


# ---- in loopback --------------------------------------------------------------------------------


def ground_fleet(tmp_path: Path, **sections) -> Path:
    """configs/fleet.toml, a 4 s scenario, ending with a landing."""
    return write_config(
        tmp_path / "fleet-ground.toml",
        FLEET,
        scenario={"duration_s": 4.0},
        runner={"end_action": "land", **sections.pop("runner", {})},
        **sections,
    )


@pytest.mark.timeout(120)
def test_two_vehicles_on_the_ground_take_off_fly_and_land(tmp_path):
    log_dir = tmp_path / "run"
    cmd = ["sim", "--vehicles", "2", "--free-ports", "--spawn", "ground", "--lockstep", "--no-report"]
    cmd += ["--config", str(ground_fleet(tmp_path))]
    proc = subprocess.run(
        [sys.executable, "-m", "offboard_cli", *cmd, "--log-dir", str(log_dir)],
        capture_output=True,
        text=True,
        timeout=100,
    )
    assert proc.returncode == 0, (proc.stdout, proc.stderr[-3000:])
    summary = json.loads((log_dir / "fleet.json").read_text())
    assert [v["outcome"] for v in summary["vehicles"]] == ["completed"] * 2
    assert [v["failsafe"] for v in summary["vehicles"]] == [None, None]
    assert [v["bound_violations"] for v in summary["vehicles"]] == [0, 0]
    # lockstep, so that a loaded machine's missed cycles do not count (in real time 385-401 were
    # seen); a vehicle whose scenario starts a few cycles after the other's ends with the fleet
    # (401 and 398 seen), so not every vehicle flies all 401 rows
    assert all(390 <= v["scenario_rows"] <= 401 for v in summary["vehicles"]), summary["vehicles"]
    assert summary["ground_check"] == {
        "refusal": None,
        "notes": ["vehicles 0 -> 1: measured (east, north) (-0.87, -1.50) m, formation (-0.87, -1.50) m"],
    }
    sep = summary["separation"]
    assert sep["separation_violations"] == 0 and sep["min_separation_m"] > 0.5
    assert sep["aligned_min_true_m"] > 0.5
    for i, place in enumerate(((0.0, 1.0), (-0.866025, -0.5))):
        vsum = json.loads((log_dir / f"vehicle-{i}" / "summary.json").read_text())
        assert vsum["info"]["landed_start"] is True
        assert vsum["info"]["start_scenario_enu_m"] == pytest.approx([*place, -2.5], abs=0.01)  # at its place
        assert any(e["text"].startswith("landed and disarmed") for e in vsum["events"])
    assert "Traceback" not in proc.stderr


@pytest.mark.timeout(120)
def test_vehicles_standing_where_the_formation_does_not_say_are_refused_before_arming(tmp_path, capsys):
    from offboard_cli import main
    from offboard_cli.sim_fleet import FleetVehicle, _start_all, home_args

    cfg_path = ground_fleet(tmp_path)
    configs = fleet_configs([config_mod.load(cfg_path)], 2)
    wrong = [(0.0, 1.0), (-0.866025 + 1.0, -0.5)]  # vehicle 1 stands 1 m east of its place
    vehicles = [
        FleetVehicle(i, False, config=cfg_path, spawn="ground", extra_args=home_args(configs[i], wrong[i]))
        for i in range(2)
    ]
    log_dir = tmp_path / "run"
    try:
        _start_all(vehicles, quiet=True)
        argv = ["fleet", "--config", str(cfg_path), "--lockstep", "--quiet", "--log-dir", str(log_dir)]
        code = main([*argv, "--connect", vehicles[0].connect, "--connect", vehicles[1].connect])
    finally:
        for v in vehicles:
            v.stop()
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 4
    # vehicle 1's estimate carries its home to its take-off point: a few millimetres of noise
    assert re.fullmatch(
        r"offboard fleet: vehicles 0 and 1 do not stand where the formation says: "
        r"vehicle 1 is \(\+0\.1[34], -1\.50\) m \(east, north\) from vehicle 0 by their HOME_POSITIONs, "
        r"the formation's offsets say \(-0\.87, -1\.50\) m: "
        r"(0\.99|1\.00|1\.01) m off, more than 0\.25 m \(half fleet\.min_separation_m\); place them at their "
        r"formation places or set fleet\.offsets_m to where they stand; no vehicle armed",
        err[-1],
    ), err[-1]
    summary = json.loads((log_dir / "fleet.json").read_text())
    assert [v["outcome"] for v in summary["vehicles"]] == ["refused", "refused"]
    for i in range(2):  # nothing was armed: no ARM sent, no setpoint streamed
        vsum = json.loads((log_dir / f"vehicle-{i}" / "summary.json").read_text())
        assert not any("sent ARM" in e["text"] for e in vsum["events"]), vsum["events"]
    assert math.isfinite(summary["separation"]["samples"]) and summary["separation"]["samples"] == 0
