"""Waiting for ArduPilot's own take-off (offboard/runner/takeoff.py) and the plan made again from
where the vehicle is once it is up, without a vehicle (the loopback flights: tests/test_baseline.py)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import loading as config
from offboard.link.autopilot import ARDUPILOT
from offboard.link.modes import CopterMode
from offboard.runner import Baseline, EngageStep, Fault, RunnerSettings, VehicleAtStart, make_plan
from offboard.runner.journal import Journal
from offboard.runner.plan import from_where_it_is
from offboard.runner.takeoff import (
    TAKEOFF_TOLERANCE_M,
    TakeoffView,
    TakeoffWait,
    landed_state_name,
    takeoff_timeout_s,
)

ARDU = Path(__file__).resolve().parent.parent / "configs" / "ardupilot-sitl.toml"
ON_GROUND, TAKEOFF, IN_AIR = mav.MAV_LANDED_STATE_ON_GROUND, mav.MAV_LANDED_STATE_TAKEOFF, mav.MAV_LANDED_STATE_IN_AIR


def wait(now: float = 0.0) -> tuple[TakeoffWait, Journal]:
    j = Journal(lambda: now)
    return TakeoffWait("ArduPilot", 3.0, j, now), j


@pytest.mark.parametrize(
    ("view", "up"),
    [
        (TakeoffView(3.0, 0.0, IN_AIR, True), True),  # ArduPilot's take-off complete, there, at rest
        (TakeoffView(3.0 - TAKEOFF_TOLERANCE_M + 0.01, 0.1, IN_AIR, True), True),
        (TakeoffView(3.0, 0.0, TAKEOFF, True), False),  # still in the take-off sub-mode, not complete
        (TakeoffView(2.9, 2.0, TAKEOFF, True), False),  # climbing through: a transfer at rest would overshoot
        (TakeoffView(3.0, 0.0, ON_GROUND, True), False),  # land_complete: a position target would not fly
        (TakeoffView(2.5, 0.0, IN_AIR, True), False),  # too low
        (TakeoffView(3.0, 0.5, IN_AIR, True), False),  # still moving
        (TakeoffView(3.0, 0.0, None, True), True),  # no landed state reported: armed and there
        (TakeoffView(3.0, 0.0, None, False), False),
    ],
)
def test_up_means_the_takeoff_is_complete_near_the_altitude_and_slow(view, up):
    w, _ = wait()
    assert w.up(view) is up


def test_the_wait_logs_its_progress_then_is_up():
    w, j = wait()
    assert w.check(0.0, TakeoffView(0.0, 0.0, ON_GROUND, True)) == (False, None)
    assert w.check(0.5, TakeoffView(0.5, 2.0, TAKEOFF, True)) == (False, None)  # less than a second later
    assert w.check(1.0, TakeoffView(1.6, 2.5, TAKEOFF, True)) == (False, None)
    assert w.check(3.2, TakeoffView(2.98, 0.02, IN_AIR, True)) == (True, None)
    texts = [e.text for e in j.events]
    assert texts == [
        "waiting for ArduPilot's take-off: z 0.00 m of 3.00 m, climbing 0.00 m/s (ON_GROUND, armed)",
        "waiting for ArduPilot's take-off: z 1.60 m of 3.00 m, climbing 2.50 m/s (TAKEOFF, armed)",
        "ArduPilot's take-off is up (3.2 s): z 2.98 m of 3.00 m, climbing 0.02 m/s (IN_AIR, armed)",
    ]
    assert "nothing streamed until ArduPilot's own take-off is complete (IN_AIR) within 0.2 m of 3.00 m" in w.intro()


def test_not_up_in_time_is_a_fault_with_the_vehicles_state():
    w, _ = wait(10.0)
    assert w.timeout_s == pytest.approx(takeoff_timeout_s(3.0)) == pytest.approx(16.0)
    assert w.check(10.0 + 16.0, TakeoffView(0.0, 0.0, ON_GROUND, True)) == (False, None)  # at the limit: not yet
    up, found = w.check(10.0 + 16.01, TakeoffView(0.01, 0.0, ON_GROUND, True))
    assert not up and found is not None and found.fault is Fault.TAKEOFF_TIMEOUT
    assert found.detail == (
        "ArduPilot's take-off did not reach 3.00 m within 16 s: "
        "z 0.01 m of 3.00 m, climbing 0.00 m/s (ON_GROUND, armed)"
    )


def test_landed_state_names():
    assert landed_state_name(ON_GROUND) == "ON_GROUND" and landed_state_name(IN_AIR) == "IN_AIR"
    assert landed_state_name(None) == landed_state_name(0) == "landed state not reported"


def test_once_up_the_transfer_starts_where_the_vehicle_is_and_the_origin_stays_the_takeoff_point():
    cfg = config.load(ARDU, "figure-eight")
    s = RunnerSettings.from_config(cfg, baseline=Baseline.POSITION)
    landed = VehicleAtStart((1.0, 2.0, -0.1), 0.0, False, int(CopterMode.STABILIZE), ON_GROUND)
    plan = make_plan(cfg, s, ARDUPILOT.position_baseline(), landed)
    assert plan.engage_steps[-1] is EngageStep.TAKEOFF and plan.takeoff_alt_m == pytest.approx(3.0)
    assert plan.origin_enu_m == pytest.approx((1.0, 2.0, -0.1))  # the take-off point (origin_altitude_m 0)
    up = from_where_it_is(cfg, s, plan, (1.05, 2.0, 2.85), math.radians(10.0))
    assert up.origin_enu_m == plan.origin_enu_m and up.landed_start  # the take-off point is still the origin
    assert up.start_scenario_enu_m == pytest.approx((0.05, 0.0, 2.95))
    t = up.transfer
    assert t is not None
    # the transfer's reference starts at the vehicle (not on the ground) and ends at the initial position
    assert t.reference.sample(0.0).pos_enu_m == pytest.approx((0.05, 0.0, 2.95))
    assert t.reference.sample(0.0).yaw_enu_rad == pytest.approx(math.radians(10.0))
    assert t.reference.sample(t.duration_s).pos_enu_m == pytest.approx(cfg.initial_position_enu_m)
    lo, hi = t.params.bounds.lower_m, t.params.bounds.upper_m
    assert all(lo[i] < up.start_scenario_enu_m[i] < hi[i] for i in range(3))
    # at the initial position already: still a (short) transfer and the settle, the vehicle is still moving
    there = from_where_it_is(cfg, s, plan, (1.0, 2.0, 2.9), 0.0)
    assert there.transfer is not None and there.transfer.duration_s == pytest.approx(2.0)
