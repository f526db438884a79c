"""Cold boot, on loopback: the runner started with a booting simulated vehicle (`--boot S`: its
estimate converges from ~4 m off over S s and it refuses to arm meanwhile) waits for it, anchors
the take-off point at arming, flies and lands; gives up after runner.ready_timeout_s with the
vehicle's reason; re-anchors after a reset on the ground; follows a reset in flight by its delta, and
treats one beyond the barrier's slack as a fault;
and disarms a vehicle still on the ground when a failsafe fires. Both personalities."""

from __future__ import annotations

import math

import pytest
from runner_support import ROOT, write_config

from offboard.config import loading as config
from offboard.control.outer_loop import NonFiniteCommandError
from offboard.link.endpoint import parse_endpoint
from offboard.link.link import Link
from offboard.runner import Fault, Outcome, Pacing, Runner, RunnerSettings
from sim.vehicle_process import SimVehicle

pytestmark = pytest.mark.timeout(120)
CONFIGS = {"px4": ROOT / "configs" / "px4-sih.toml", "ardupilot": ROOT / "configs" / "ardupilot-sitl.toml"}
PLAIN = {"px4": "figure-eight", "ardupilot": "circle"}  # the plain law on the exact simulated vehicle
REASON = {"px4": "pre-arm checks failing (SYS_STATUS)", "ardupilot": '"PreArm: EKF3 still initialising"'}
# what a booting vehicle's reasons name while it converges (its pre-arm state; its estimator's report)
BOOT_REASONS = {"px4": ("SYS_STATUS", "ESTIMATOR_STATUS"), "ardupilot": ("PreArm:", "EKF_STATUS_REPORT")}


def fly(cfg, connect, duration_s=4.0, **kw):
    link = Link(parse_endpoint(connect))
    try:
        return Runner(
            cfg, RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=duration_s), link, **kw
        ).run()
    finally:
        link.close()


def texts(result) -> list[str]:
    return [e.text for e in result.events]


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_the_runner_waits_for_a_booting_vehicle_and_anchors_at_arming(personality):
    path = CONFIGS[personality]
    cfg = config.load(path, PLAIN[personality])
    with SimVehicle(
        personality, path, PLAIN[personality], spawn="ground", lockstep=True, extra_args=["--boot", "3"]
    ) as v:
        result = fly(cfg, v.connect)
    assert result.outcome is Outcome.COMPLETED, result.reason
    t = texts(result)
    first = next(x for x in t if x.startswith("position valid"))
    z_first = float(first.split("(")[1].split(")")[0].split(",")[2])
    assert z_first > 1.0  # connected while the estimate was far off (~4 m at boot, 1 s later 1.6 m)
    waiting = [e for e in result.events if e.text.startswith("waiting for the vehicle to be ready")]
    # the autopilot's own reason in every waiting line; which stage the last one falls in is the
    # wall clock's (the boot is 3 s of real time), so it is not asserted
    assert waiting and any(REASON[personality] in e.text for e in waiting)
    assert all(any(r in e.text for r in BOOT_REASONS[personality]) for e in waiting), [e.text for e in waiting]
    ready = next(e for e in result.events if e.text.startswith("vehicle reports it can arm"))
    arm = next(e for e in result.events if e.text == "sent ARM")
    assert arm.t_s >= ready.t_s and not any("rejected" in x or "refused" in x for x in t)
    assert any(x.startswith("armed on the ground: take-off point re-taken") for x in t)
    # the take-off point is the converged estimate (the truth: the ground at the origin), not the first
    assert math.dist(result.info["origin_local_enu_m"], (0.0, 0.0, 0.0)) < 0.05
    assert "landed and disarmed" in " | ".join(t)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_vehicle_that_never_gets_ready_ends_refused_with_its_reason(tmp_path, personality):
    # 4 s of wall time (the vehicle boots for 60 s): room for its first PreArm STATUSTEXT on a
    # loaded machine (1.5 s missed it there)
    path = write_config(tmp_path / "c.toml", CONFIGS[personality], runner={"ready_timeout_s": 4.0})
    cfg = config.load(path, PLAIN[personality])
    with SimVehicle(
        personality, path, PLAIN[personality], spawn="ground", lockstep=True, extra_args=["--boot", "60"]
    ) as v:
        result = fly(cfg, v.connect)
    assert result.outcome is Outcome.REFUSED and result.exit_code == 4
    assert result.reason.startswith("vehicle not ready to arm within 4 s: ")
    assert REASON[personality] in result.reason
    assert not any(x == "sent ARM" for x in texts(result)) and not result.rows


def test_a_reset_on_the_ground_re_anchors_the_take_off_point():
    path = CONFIGS["px4"]
    cfg = config.load(path, PLAIN["px4"])
    extra = ["--boot", "2", "--boot-reset-on-ground", "0.4"]  # during the 1 s pre-stream
    with SimVehicle("px4", path, PLAIN["px4"], spawn="ground", lockstep=True, extra_args=extra) as v:
        result = fly(cfg, v.connect)
    assert result.outcome is Outcome.COMPLETED, result.reason
    t = texts(result)
    assert any(x.startswith("estimator reset on the ground (ODOMETRY.reset_counter") for x in t)
    # the estimate jumped 1 m up: the take-off point moved with it (made before, it would be 1 m off)
    assert result.info["origin_local_enu_m"][2] == pytest.approx(1.0, abs=0.05)
    assert "landed and disarmed" in " | ".join(t)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_reset_in_flight_that_the_barrier_can_absorb_moves_the_plan_with_the_estimate(personality):
    """The estimate jumps 0.8 m up 2 s after arming (PX4: the counter counts it; ArduPilot: a
    LOCAL_POSITION_NED jump): the plan follows by the delta, so the error does not jump (before
    the fix: a failsafe; a plan left where it was would see 0.8 m of error)."""
    path = CONFIGS[personality]
    cfg = config.load(path, PLAIN[personality])
    extra = ["--boot", "2", "--boot-reset-in-flight", "2", "--boot-reset-jump", "0.8"]
    with SimVehicle(personality, path, PLAIN[personality], spawn="ground", lockstep=True, extra_args=extra) as v:
        result = fly(cfg, v.connect)
    assert result.outcome is Outcome.COMPLETED, result.reason
    followed = [x for x in texts(result) if x.startswith("estimator reset in flight") and "the plan with it" in x]
    resets = result.info["estimator_resets"]  # PX4: also its usual 5 mm one after lift-off
    assert len(followed) == len(resets) == (2 if personality == "px4" else 1), texts(result)
    (jump,) = [r for r in resets if r["delta_enu_m"][2] > 0.5]
    assert jump["delta_enu_m"] == pytest.approx([0.0, 0.0, 0.8], abs=0.02)
    errors = [math.dist(r.pos_enu_m, r.pos_ref_enu_m) for r in result.rows]
    assert max(errors) < 0.1


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_reset_in_flight_beyond_the_barriers_slack_is_a_fault_with_the_safe_action(personality):
    path = CONFIGS[personality]
    cfg = config.load(path, PLAIN[personality])
    extra = ["--boot", "2", "--boot-reset-in-flight", "2", "--boot-reset-jump", "2.0"]
    with SimVehicle(personality, path, PLAIN[personality], spawn="ground", lockstep=True, extra_args=extra) as v:
        result = fly(cfg, v.connect)
    assert result.outcome is Outcome.FAILSAFE and result.exit_code == 5
    f = result.fault
    assert f is not None and f.fault is Fault.ESTIMATOR_RESET and f.phase in ("transfer", "settle", "scenario")
    hold = "AUTO.LOITER" if personality == "px4" else "GUIDED"
    assert f.action == f"stopped streaming, sent {hold}" and f.confirmed
    assert "estimator reset in flight" in result.reason and "more than the barrier's slack" in result.reason


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_failsafe_on_the_ground_disarms_the_vehicle(personality):
    path = CONFIGS[personality]
    cfg = config.load(path, PLAIN[personality])

    def failing_step(state, ref, params, adaptive, dt):
        raise NonFiniteCommandError("injected in the first flying cycle")

    with SimVehicle(
        personality, path, PLAIN[personality], spawn="ground", lockstep=True, extra_args=["--boot", "1"]
    ) as v:
        result = fly(cfg, v.connect, step_fn=failing_step)
    assert result.outcome is Outcome.FAILSAFE
    f = result.fault
    assert f is not None and f.fault is Fault.NON_FINITE and f.phase == "transfer"
    assert f.action == "stopped streaming; still on the ground: disarm sent" and f.confirmed
    assert "vehicle disarmed on the ground" in texts(result)
