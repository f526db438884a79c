"""Estimator resets in flight, as the real autopilots make them: EKF2 resets right after every
take-off (recorded on PX4 SIH: ODOMETRY.reset_counter 13 -> 14 3 s after lift-off, the position
moving 0.3 mm and the yaw 5.5 degrees). The runner measures each reset's delta, moves the plan
with the estimate, and finds a fault only where the barrier's slack cannot absorb the jump."""

from __future__ import annotations

import math
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from pymavlink import mavutil
from runner_support import ROOT

from offboard.config import loading as config
from offboard.link.autopilot import PX4
from offboard.link.endpoint import parse_endpoint
from offboard.link.health import Health, OdometrySample, Reset, reset_delta
from offboard.link.link import Link
from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
from offboard.runner.journal import Journal
from offboard.runner.outcome import Fault
from offboard.runner.phases import Phase
from offboard.runner.plan import VehicleAtStart, make_plan
from offboard.runner.readiness import Anchoring
from sim.vehicle_process import SimVehicle

PX4_SIH = ROOT / "configs" / "px4-sih.toml"
RECORDED = Path(__file__).parent / "data" / "px4-sih" / "runner-reset-failsafe" / "flight.tlog"


def recorded_resets() -> list[Reset]:
    health, m = Health(), mavutil.mavlink_connection(str(RECORDED))
    while (msg := m.recv_match(type="ODOMETRY")) is not None:
        health.handle(msg, msg._timestamp)
    return health.resets


def test_the_recorded_px4_reset_after_take_off_is_measured_by_its_delta():
    (reset,) = recorded_resets()
    assert reset.detail == "ODOMETRY.reset_counter 13 -> 14"
    assert reset.delta_enu_m is not None and reset.delta_yaw_rad is not None
    assert math.hypot(*reset.delta_enu_m) < 1e-3  # 0.3 mm: the position hardly moved
    assert math.degrees(reset.delta_yaw_rad) == pytest.approx(5.5, abs=0.1)  # NED heading -5.5 deg


def anchoring(cfg, at_start: VehicleAtStart, resets: list[Reset]) -> Anchoring:
    link = SimpleNamespace(health=SimpleNamespace(resets=[]))
    a = Anchoring(cfg, RunnerSettings.from_config(cfg), SimpleNamespace(), at_start, link)  # type: ignore[arg-type]
    link.health.resets.extend(resets)
    return a


def test_the_recorded_reset_is_followed_on_px4_sih_and_a_metre_on_x_is_a_fault():
    cfg = config.load(PX4_SIH)
    at_start = VehicleAtStart((0.0, 0.0, 0.0), math.pi / 2, armed=True, custom_mode=0, landed_state=3)
    plan = make_plan(cfg, RunnerSettings.from_config(cfg), PX4, at_start)
    journal = Journal(time.monotonic)
    (reset,) = recorded_resets()
    a = anchoring(cfg, at_start, [reset])
    moved, fault = a.follow(reset, plan, journal)
    assert fault is None and moved is not None
    d = reset.delta_enu_m
    assert moved.origin_enu_m == pytest.approx(tuple(plan.origin_enu_m[i] + d[i] for i in range(3)))
    assert moved.yaw_offset_rad == pytest.approx(reset.delta_yaw_rad)
    assert journal.info["estimator_resets"][0]["detail"] == reset.detail
    big = Reset(0.0, "ODOMETRY.reset_counter 14 -> 15", (1.0, 0.0, 0.0), 0.0)
    assert a.room_m[0] < 1.0  # px4-sih's compensated figure-eight: 0.90 m of slack on x
    moved, fault = a.follow(big, plan, journal)
    assert moved is None and fault is not None and fault.fault is Fault.ESTIMATOR_RESET
    assert f"1000 mm on x is more than the barrier's slack there ({1e3 * a.room_m[0]:.0f} mm)" in fault.detail
    unknown = Reset(0.0, "ODOMETRY.reset_counter 15 -> 16")
    moved, fault = a.follow(unknown, plan, journal)
    assert moved is None and fault is not None and "unknown size" in fault.detail


def test_a_reset_delta_is_the_jump_beyond_the_samples_own_motion():
    a = OdometrySample(1.0, (1.0, 2.0, 3.0), (0.5, 0.0, -1.0), 0.1, 0.2)
    b = OdometrySample(1.02, (1.011, 2.0, 2.98 + 0.004), (0.5, 0.0, -1.0), 0.1 + 0.2 * 0.02 - 0.05, 0.2)
    delta, yaw = reset_delta(a, b)
    assert delta == pytest.approx((0.001, 0.0, 0.004), abs=1e-12)
    assert yaw == pytest.approx(-0.05)
    assert reset_delta(a, OdometrySample(1.3, b.pos_enu_m, b.vel_enu_m_s, 0.0, 0.0)) is None  # 0.3 s apart
    assert reset_delta(None, b) is None


def fly(cfg, connect, duration_s=3.0):
    link = Link(parse_endpoint(connect))
    try:
        s = RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=duration_s)
        return Runner(cfg, s, link).run()
    finally:
        link.close()


def test_the_simulated_px4_resets_after_take_off_as_ekf2_does_and_the_flight_goes_on():
    """The class of failure the real PX4 showed (every flight a failsafe 3 s after take-off) is in
    every loopback PX4 flight from the ground now: the simulated PX4's estimate steps 5 mm 3 s after
    lift-off and its reset counter counts it."""
    cfg = config.load(PX4_SIH, "hover")
    with SimVehicle("px4", PX4_SIH, "hover", spawn="ground", lockstep=True) as v:
        result = fly(cfg, v.connect)
    assert result.outcome is Outcome.COMPLETED, result.reason
    (reset,) = result.info["estimator_resets"]
    assert reset["detail"] == "ODOMETRY.reset_counter 0 -> 1"
    assert reset["delta_enu_m"] == pytest.approx([0.003, -0.004, 0.0], abs=5e-4)
    errors = [math.dist(r.pos_enu_m, r.pos_ref_enu_m) for r in result.rows]
    assert max(errors) < 0.05


def test_without_the_take_off_reset_the_simulated_px4_reports_none():
    cfg = config.load(PX4_SIH, "hover")
    extra = ["--no-takeoff-reset"]
    with SimVehicle("px4", PX4_SIH, "hover", spawn="ground", lockstep=True, extra_args=extra) as v:
        result = fly(cfg, v.connect, duration_s=1.0)
    assert result.outcome is Outcome.COMPLETED, result.reason
    assert "estimator_resets" not in result.info


def test_two_resets_seen_in_one_cycle_move_the_plan_by_both():
    cfg = config.load(PX4_SIH)
    at_start = VehicleAtStart((0.0, 0.0, 0.0), math.pi / 2, armed=False, custom_mode=0, landed_state=1)
    plan = make_plan(cfg, RunnerSettings.from_config(cfg), PX4, at_start)
    first = Reset(0.0, "ODOMETRY.reset_counter 1 -> 2", (0.01, 0.0, 0.0), 0.1)
    second = Reset(0.0, "ODOMETRY.reset_counter 2 -> 3", (0.0, 0.02, 0.0), -0.05)
    a = anchoring(cfg, at_start, [first, second])
    in_air = SimpleNamespace(landed_state=2)  # MAV_LANDED_STATE_IN_AIR
    a.link.telemetry = SimpleNamespace(status=in_air)  # type: ignore[attr-defined]
    moved, fault = a.check(Phase.SCENARIO, None, True, Journal(time.monotonic), plan)  # type: ignore[arg-type]
    assert fault is None and moved is not None
    o = plan.origin_enu_m
    assert moved.origin_enu_m == pytest.approx((o[0] + 0.01, o[1] + 0.02, o[2]))
    assert moved.yaw_offset_rad == pytest.approx(0.05)
