"""The position baseline (`--baseline position`): the reference flown by the autopilot's own
position controller through SET_POSITION_TARGET_LOCAL_NED. The encoding (exact fields, NED/ENU and
yaw, decoded back by the simulated vehicle), the plan and engage steps of the baseline profile, the
producer's failsafe and record, and whole loopback flights with each personality."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav
from runner_support import ROOT, assert_scenario_flown, write_config
from test_runner_phases import AIRBORNE, CFG, S, state

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.control.types import ReferenceSample
from offboard.conversions.thrust_model import ThrustModel
from offboard.link import position_target as pt
from offboard.link.autopilot import ARDUPILOT, PX4
from offboard.link.endpoint import parse_endpoint
from offboard.link.link import Link
from offboard.link.mav import mavlink
from offboard.link.modes import CopterMode
from offboard.link.setpoint import thrust_range
from offboard.records.analysis import analyze_inputs
from offboard.records.flight_log import metrics_of
from offboard.runner import (
    Baseline,
    EngageStep,
    Fault,
    Outcome,
    Pacing,
    Phase,
    Runner,
    RunnerSettings,
    make_plan,
    takeoff,
)
from offboard.runner.baseline import PositionBaseline
from offboard.runner.flight import FlightControl
from offboard.runner.journal import Journal
from offboard.runner.plan import VehicleAtStart
from offboard_cli import main
from sim.setpoint import position_target_of as sim_decode
from sim.vehicle_process import SimVehicle

SIH = ROOT / "configs" / "px4-sih.toml"
ARDU = ROOT / "configs" / "ardupilot-sitl.toml"

# a reference sample of the scenario frame (ENU), and the origin of that frame in the local frame
REF = ReferenceSample((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.01, 0.02, 0.03), math.radians(30.0))
ORIGIN = (10.0, 20.0, -0.5)


def _wire(sp: pt.PositionTargetSetpoint):
    """Encode, pack and parse again: the message as the vehicle receives it."""
    m = mavlink().MAVLink(None, srcSystem=255, srcComponent=190)
    buf = pt.encode(m, sp, 1, 1, 1234).pack(m)
    return mavlink().MAVLink(None).parse_char(buf)


# ---- the encoding --------------------------------------------------------------------------------


def test_the_message_carries_the_reference_in_local_ned_with_its_yaw():
    msg = _wire(pt.position_target_of(REF, ORIGIN))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.time_boot_ms, msg.target_system, msg.target_component) == (1234, 1, 1)
    assert msg.coordinate_frame == mav.MAV_FRAME_LOCAL_NED
    # position, velocity, acceleration and yaw used; the yaw rate ignored; accelerations, not forces
    assert msg.type_mask == mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    assert not msg.type_mask & mav.POSITION_TARGET_TYPEMASK_FORCE_SET
    # NED: north = ENU y, east = ENU x, down = -ENU z; the position moved by the origin first
    assert (msg.x, msg.y, msg.z) == pytest.approx((22.0, 11.0, -2.5), abs=1e-6)
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((0.2, 0.1, -0.3), abs=1e-6)
    assert (msg.afx, msg.afy, msg.afz) == pytest.approx((0.02, 0.01, -0.03), abs=1e-6)
    # ENU yaw 30 deg (from east, counter-clockwise) is heading 60 deg (from north, clockwise)
    assert msg.yaw == pytest.approx(math.radians(60.0), abs=1e-6)
    assert msg.yaw_rate == 0.0


@pytest.mark.parametrize("yaw_enu_deg", [-179.0, -90.0, 0.0, 45.0, 90.0, 135.0, 180.0])
def test_the_target_round_trips_through_our_inverse_and_the_vehicles_decoder(yaw_enu_deg):
    ref = ReferenceSample(REF.pos_enu_m, REF.vel_enu_m_s, REF.acc_enu_m_s2, math.radians(yaw_enu_deg))
    sp = pt.position_target_of(ref, ORIGIN)
    back = pt.reference_of(sp, ORIGIN)
    assert back.pos_enu_m == pytest.approx(ref.pos_enu_m, abs=1e-12)
    assert back.vel_enu_m_s == pytest.approx(ref.vel_enu_m_s) and back.acc_enu_m_s2 == pytest.approx(ref.acc_enu_m_s2)
    assert math.cos(back.yaw_enu_rad - ref.yaw_enu_rad) == pytest.approx(1.0, abs=1e-12)
    # what the simulated vehicle reads from the wire: the local ENU target, every field used
    got = sim_decode(_wire(sp))
    assert not isinstance(got, str)
    local = tuple(r + o for r, o in zip(ref.pos_enu_m, ORIGIN))
    assert got.pos_enu_m == pytest.approx(local, abs=1e-5)  # float32 on the wire
    assert got.vel_enu_m_s == pytest.approx(ref.vel_enu_m_s, abs=1e-6)
    assert got.acc_enu_m_s2 == pytest.approx(ref.acc_enu_m_s2, abs=1e-6)
    assert got.yaw_enu_rad is not None and math.cos(got.yaw_enu_rad - ref.yaw_enu_rad) == pytest.approx(1.0, abs=1e-9)
    assert got.yaw_rate_rad_s is None


def test_a_non_finite_reference_is_never_encoded():
    with pytest.raises(pt.InvalidPositionTargetError):
        pt.position_target_of(ReferenceSample((math.nan, 0.0, 0.0)), ORIGIN)
    with pytest.raises(pt.InvalidPositionTargetError):
        pt.position_target_of(REF, (0.0, math.inf, 0.0))
    bad = pt.PositionTargetSetpoint((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, math.nan, 0.0), 0.0)
    with pytest.raises(pt.InvalidPositionTargetError):
        pt.encode(mavlink().MAVLink(None), bad, 1, 1, 0)


# ---- the baseline profile and plan ---------------------------------------------------------------


def test_the_baseline_profiles():
    assert PX4.position_baseline() is PX4  # OFFBOARD takes position targets as it takes attitudes
    ap = ARDUPILOT.position_baseline()
    assert ap.offboard_mode == CopterMode.GUIDED and ap.hold_mode == CopterMode.BRAKE
    assert ap.takeoff_when_landed and ap.is_offboard(CopterMode.GUIDED)
    assert not ap.is_offboard(CopterMode.GUIDED_NOGPS)  # takes no position target
    assert ARDUPILOT.offboard_mode == CopterMode.GUIDED_NOGPS  # ours is unchanged


def test_ardupilot_landed_arms_in_guided_then_takes_off_to_the_initial_height():
    cfg = config.load(ARDU, "figure-eight")
    s = RunnerSettings.from_config(cfg, baseline=Baseline.POSITION)
    landed = VehicleAtStart((0.0, 0.0, 0.0), 0.0, False, int(CopterMode.STABILIZE), mav.MAV_LANDED_STATE_ON_GROUND)
    plan = make_plan(cfg, s, ARDUPILOT.position_baseline(), landed)
    assert plan.engage_steps == (EngageStep.OFFBOARD, EngageStep.ARM, EngageStep.TAKEOFF)
    assert plan.takeoff_alt_m == pytest.approx(3.0) and plan.transfer is not None
    # ours: no take-off command, GUIDED_NOGPS
    assert make_plan(cfg, s, ARDUPILOT, landed).engage_steps == (EngageStep.OFFBOARD, EngageStep.ARM)
    # armed in GUIDED (ArduPilot holding on its own) is taken over, not refused
    hovering = VehicleAtStart((0.0, 0.0, 3.0), 0.0, True, int(CopterMode.GUIDED), mav.MAV_LANDED_STATE_IN_AIR)
    plan = make_plan(cfg, s, ARDUPILOT.position_baseline(), hovering)
    assert plan.refusal is None and plan.engage_steps == (EngageStep.OFFBOARD,) and not plan.prestream


# ---- the producer in the flight phase ------------------------------------------------------------


def baseline_control(v: VehicleAtStart) -> FlightControl:
    model = ThrustModel(CFG.model.mass_kg, CFG.model.gravity_m_s2, 0.5)
    rng = thrust_range(model, CFG.limits.thrust_min_n, CFG.limits.thrust_max_n)
    plan = make_plan(CFG, S, PX4, v)

    def no_outer_law(*args):
        pytest.fail("the outer law ran for the baseline")

    return FlightControl(CFG, S, plan, model, rng, no_outer_law, Journal(lambda: 0.0), None, PositionBaseline())


def test_the_baseline_sends_the_reference_and_records_no_outer_law():
    fc = baseline_control(AIRBORNE)
    assert fc.start(state(0.0))[0] is Phase.SCENARIO
    step = fc.step(state(0.5), Phase.SCENARIO, 0.5)
    assert step.fault is None and isinstance(step.setpoint, pt.PositionTargetSetpoint)
    ref = fc.plan.reference.sample(0.5)
    assert step.setpoint == pt.position_target_of(ref, fc.plan.origin_enu_m)
    rec = step.record
    assert rec is not None and rec.pos_ref_enu_m == ref.pos_enu_m
    for value in (rec.thrust_n, rec.tilt_limited, rec.thrust_norm, *rec.q_wxyz_ned_frd, *rec.eta_hat_m_s2):
        assert math.isnan(value)
    # before the flight: stay where you are
    hold = fc.safe_setpoint(state(0.0, (1.0, 2.0, 3.0)))
    assert isinstance(hold, pt.PositionTargetSetpoint) and hold.pos_ned_m == (2.0, 1.0, -3.0)
    assert hold.vel_ned_m_s == (0.0, 0.0, 0.0)


def test_leaving_the_bounds_is_the_same_failsafe_for_the_baseline():
    fc = baseline_control(AIRBORNE)
    fc.start(state(0.0))
    step = fc.step(state(0.01, (2.5, 0.0, 0.0)), Phase.SCENARIO, 0.01)
    assert step.fault is not None and step.fault.fault is Fault.OUT_OF_BOUNDS and step.setpoint is None
    assert step.record is not None and step.record.pos_enu_m[0] == 2.5


# ---- loopback flights ----------------------------------------------------------------------------


def sent_setpoints(tlog) -> dict[str, int]:
    """How many SET_* setpoints we sent (source system 255 is the runner in the tlog)."""
    counts = {"SET_POSITION_TARGET_LOCAL_NED": 0, "SET_ATTITUDE_TARGET": 0}
    log = mavutil.mavlink_connection(str(tlog))
    while (m := log.recv_match(type=list(counts))) is not None:
        counts[m.get_type()] += 1
    return counts


# RMS vs estimate over t >= 10 s of the simulated vehicle's own position controller (sim/hold_controller:
# PD + integral, no drag model) on the figure-eight, lockstep: PX4 personality 220.2 or 227.5 mm,
# ArduPilot 36.35 or 36.93 mm, as the flight starts at vehicle time ~1 s or ~2 s (the set-up runs in
# real time; the disturbance's phase moves with it)
CASES = {
    "px4": (SIH, "figure-eight", (0.215, 0.235), "px4-sih"),
    "ardupilot": (ARDU, "figure-eight", (0.035, 0.0385), "ardupilot-sitl"),
}


@pytest.mark.parametrize(
    "personality",
    # ArduPilot's is slow-marked for the suite's time: its baseline from the ground runs by default
    ["px4", pytest.param("ardupilot", marks=pytest.mark.slow)],
)
def test_offboard_sim_baseline_position(tmp_path, capsys, personality):
    cfg_path, preset, (rms_lo_m, rms_hi_m), data = CASES[personality]
    log_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "offboard_cli", "sim", "--config", str(cfg_path), "--preset", preset]
    cmd += ["--personality", personality, "--baseline", "position", "--log-dir", str(log_dir), "--quiet"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads((log_dir / "summary.json").read_text())
    assert summary["baseline"] == "position" and summary["outcome"] == "completed"
    assert "in_process" not in summary  # the in-process study flies our controller
    # only position targets went out (the pre-stream included), one per cycle
    counts = sent_setpoints(log_dir / "flight.tlog")
    assert counts["SET_ATTITUDE_TARGET"] == 0
    assert summary["scenario_cycles"] == 4001  # the last row ends the flight: nothing sent for it
    assert counts["SET_POSITION_TARGET_LOCAL_NED"] >= 4000
    # the record: the same columns, the scenario rows, the outer law's columns NaN
    m = summary["metrics"]
    assert not m["bound_violation"]
    assert rms_lo_m < m["rms_position_error_m"] < rms_hi_m
    rows = np.genfromtxt(log_dir / "flight.csv", delimiter=",", names=True)
    assert np.isnan(rows["U1"]).all() and np.isnan(rows["thrust_norm"]).all()
    assert (rows["phase"] == 2).sum() == 4001
    # offboard analyze treats it as any flight: the same figure from the files alone
    res = analyze_inputs(str(log_dir), None)
    assert res["rms_vs_estimate_m"] == pytest.approx(m["rms_position_error_m"], rel=1e-3)
    # side by side with the recorded real baseline (the autopilot's own controller, flown by hand)
    native = ROOT / "tests" / "data" / data / "native-figure-eight"
    assert main(["analyze", str(log_dir), str(native)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].startswith("flown by") and "autopilot (position)" in lines[1]
    assert lines[1].endswith("(no summary)")
    row = next(line for line in lines if line.startswith("vs the estimate")).split()
    assert float(row[-2]) == pytest.approx(1000 * m["rms_position_error_m"], abs=0.06)


def takeoff_in_tlog(tlog) -> tuple[list[float], list[float]]:
    """From the offboard link's tlog: the height (m, up) of each LOCAL_POSITION_NED at the
    moment each of our SET_POSITION_TARGET_LOCAL_NED went out after our MAV_CMD_NAV_TAKEOFF, and
    the height of what that target asked for."""
    log = mavutil.mavlink_connection(str(tlog))
    sent_takeoff, z_vehicle = False, math.nan
    at_send, asked = [], []
    while (
        m := log.recv_match(type=["COMMAND_LONG", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"])
    ) is not None:
        if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_NAV_TAKEOFF:
            sent_takeoff = True
        elif m.get_type() == "LOCAL_POSITION_NED":
            z_vehicle = -m.z
        elif m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and sent_takeoff:
            at_send.append(z_vehicle)
            asked.append(-m.z)
    return at_send, asked


def fly_ardupilot_baseline_from_the_ground(tmp_path, duration_s: float = 12.0, display=None):
    cfg = config.load(ARDU, "figure-eight")
    settings = RunnerSettings.from_config(
        cfg, pacing=Pacing.LOCKSTEP, duration_s=duration_s, baseline=Baseline.POSITION
    )
    with SimVehicle("ardupilot", ARDU, "figure-eight", spawn="ground", lockstep=True) as v:
        link = Link(parse_endpoint(v.connect), tlog_path=tmp_path / "flight.tlog")
        if display is not None:
            display.vehicle = v
        try:
            result = Runner(cfg, settings, link, display=display).run()
        finally:
            link.close()
    return cfg, result


def test_ardupilot_baseline_from_the_ground_takes_off_with_nav_takeoff(tmp_path):
    """ArduPilot keeps a landed vehicle on the ground under position targets (the real ArduCopter
    SITL did, tests/data/ardupilot-sitl/baseline-no-takeoff; so does the simulated one): after the
    TAKEOFF the runner streams nothing until ArduPilot's own take-off is complete near the take-off
    altitude, then flies the transfer from there. The runner that streamed at once failed here:
    the vehicle stayed on the ground and ArduPilot disarmed it (left offboard: vehicle disarmed)."""
    cfg, result = fly_ardupilot_baseline_from_the_ground(tmp_path)
    assert result.outcome is Outcome.COMPLETED, result.reason
    texts = [e.text for e in result.events]
    steps = ("SET_MODE GUIDED accepted", "ARM accepted", "TAKEOFF accepted")
    order = [t.split(" (")[0] for t in texts if t.split(" (")[0] in steps]
    assert order == ["SET_MODE GUIDED accepted", "ARM accepted", "TAKEOFF accepted"]
    joined = " | ".join(texts)
    assert "waiting for ArduPilot's take-off: z " in joined and "landed and disarmed" in joined
    up = next(i for i, t in enumerate(texts) if t.startswith("ArduPilot's take-off is up"))
    assert "(IN_AIR, armed)" in texts[up] and texts[up + 1].startswith("flight started: transfer")
    assert texts.index(next(t for t in texts if t.startswith("TAKEOFF accepted"))) < up
    # nothing went out between the TAKEOFF and the take-off's end; the first target is where the vehicle is
    at_send, asked = takeoff_in_tlog(tmp_path / "flight.tlog")
    assert at_send and min(at_send) > 3.0 - 0.25, min(at_send)
    assert abs(asked[0] - at_send[0]) < 0.05  # the transfer starts from the vehicle, not from the ground
    m, rec, scn = metrics_of(result, cfg)
    assert (rec.column("phase") == 0).any() and not m["bound_violation"]
    assert rec.column("z")[0] > 3.0 - 0.25  # the record's first row: already up (scenario frame = take-off point)
    assert_scenario_flown(scn, 12.0, 100.0)
    assert sent_setpoints(tmp_path / "flight.tlog")["SET_ATTITUDE_TARGET"] == 0


class KillWhileClimbing:
    """A display that kills the simulated vehicle (its own process, by its PID) at the first
    progress line of the take-off wait that shows the vehicle climbing."""

    vehicle: SimVehicle | None = None
    killed_at: str | None = None

    def event(self, ev) -> None:
        if self.killed_at is None and ev.text.startswith("waiting for ArduPilot's take-off") and "(TAKEOFF," in ev.text:
            self.killed_at = ev.text
            assert self.vehicle is not None and self.vehicle.proc is not None
            self.vehicle.proc.kill()

    def status(self, st) -> None:
        pass


def test_the_monitor_watches_the_takeoff_wait(tmp_path):
    """The vehicle lost in the middle of ArduPilot's take-off: the lost link is found in the take-off
    phase and its failsafe acts (nothing to confirm over a dead link)."""
    display = KillWhileClimbing()
    _, result = fly_ardupilot_baseline_from_the_ground(tmp_path, display=display)
    assert display.killed_at is not None
    assert result.outcome is Outcome.FAILSAFE, result.reason
    assert result.fault is not None and result.fault.fault is Fault.LOST_HEARTBEAT
    assert result.fault.phase == "takeoff" and "BRAKE (best effort)" in result.fault.action
    assert not result.rows  # the flight never started


@pytest.mark.parametrize(
    ("timeout_s", "action"),
    [(0.05, "still on the ground: disarm sent"), (1.3, "sent BRAKE")],
    ids=["on-the-ground", "climbing"],
)
def test_a_takeoff_that_is_not_up_in_time_is_a_failsafe(tmp_path, monkeypatch, timeout_s, action):
    """The take-off's timeout (16 s for 3 m; shortened here): one line with the vehicle's state, and
    the failsafe's action: disarmed when still on the ground (the 0.5 s spool-up), held when climbing."""
    monkeypatch.setattr(takeoff, "TAKEOFF_BASE_S", timeout_s)
    monkeypatch.setattr(takeoff, "TAKEOFF_MIN_CLIMB_M_S", 1e9)
    _, result = fly_ardupilot_baseline_from_the_ground(tmp_path)
    assert result.outcome is Outcome.FAILSAFE and result.exit_code == 5
    f = result.fault
    assert f is not None and f.fault is Fault.TAKEOFF_TIMEOUT and f.phase == "takeoff"
    assert f.detail.startswith(f"ArduPilot's take-off did not reach 3.00 m within {timeout_s:g} s: z ")
    assert action in f.action and f.confirmed
    assert "\n" not in result.reason and result.reason.startswith("failsafe: takeoff timeout: ArduPilot's take-off")
    assert not result.rows


@pytest.mark.slow
def test_px4_baseline_from_the_ground_takes_off_in_offboard():
    cfg = config.load(SIH)
    settings = RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=12.0, baseline=Baseline.POSITION)
    with SimVehicle("px4", SIH, None, spawn="ground", lockstep=True) as v:
        link = Link(parse_endpoint(v.connect))
        try:
            result = Runner(cfg, settings, link).run()
        finally:
            link.close()
    assert result.outcome is Outcome.COMPLETED, result.reason
    texts = " | ".join(e.text for e in result.events)
    assert "SET_MODE OFFBOARD accepted" in texts and "TAKEOFF" not in texts and "landed and disarmed" in texts
    m, rec, scn = metrics_of(result, cfg)
    assert (rec.column("phase") == 0).any() and not m["bound_violation"]
    assert_scenario_flown(scn, 12.0, 100.0)


def test_leaving_the_bounds_under_the_baseline_holds_in_brake_on_ardupilot(tmp_path):
    """The same failsafe end to end: bounds just outside the figure-eight's x extent (2.0 m) that the
    simulated controller's ~26 mm overshoot leaves; ArduPilot's hold for the baseline is BRAKE."""
    preset = {
        "scenario": {"trajectory": "figure_eight"},
        "trajectory": {"center_m": [0.0, 0.0, 3.0], "half_length_m": 2.0, "half_width_m": 1.0, "omega_rad_s": 0.3},
        "bounds": {"lower_m": [-2.8, -1.5, 1.2], "upper_m": [2.01, 1.5, 5.0]},
    }
    cfg_path = write_config(tmp_path / "tight.toml", base=ARDU, presets={"figure-eight": preset})
    with pytest.raises(ConfigError, match="stable only from"):
        config.load(cfg_path, "figure-eight")  # too near the bound for our barrier law
    cfg = config.load(cfg_path, "figure-eight", barrier_law=False)  # the baseline does not fly it
    settings = RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, baseline=Baseline.POSITION)
    with SimVehicle("ardupilot", cfg_path, "figure-eight", spawn="hover", lockstep=True) as v:
        link = Link(parse_endpoint(v.connect), tlog_path=tmp_path / "flight.tlog")
        try:
            result = Runner(cfg, settings, link).run()
        finally:
            link.close()
    assert result.outcome is Outcome.FAILSAFE, result.reason
    assert result.fault is not None and result.fault.fault is Fault.OUT_OF_BOUNDS
    assert result.fault.phase == "scenario" and result.fault.latency_s < 0.5
    assert result.fault.confirmed and "vehicle in BRAKE" in " | ".join(e.text for e in result.events)
    last = result.rows[-1]
    assert last.pos_enu_m[0] >= 2.01  # the record ends on the state that left the bounds
    assert sent_setpoints(tmp_path / "flight.tlog")["SET_ATTITUDE_TARGET"] == 0
