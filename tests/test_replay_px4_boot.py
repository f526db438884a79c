"""The recorded cold boot of real PX4 SIH (`runner-at-boot`) replayed through the readiness logic.

tests/data/px4-sih/runner-at-boot/ holds a trimmed copy of that flight's two links: flight.tlog
(the offboard link: the vehicle's HEARTBEAT, SYS_STATUS, ESTIMATOR_STATUS, ODOMETRY,
EXTENDED_SYS_STATE, COMMAND_ACK, and the runner's ARM commands) and second-link.tlog (PX4's GCS
link: HEARTBEAT, SYS_STATUS, ESTIMATOR_STATUS; the offboard link's recording ends before the one
SYS_STATUS with the pre-arm bit set). The runner of that day connected 0.7 s after PX4 started,
anchored at ENU z = +1.85 m, had three ARMs TEMPORARILY_REJECTED, the fourth accepted, and its
out-of-bounds failsafe fired in the first cycle with the estimate at z = -0.56 m.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import loading as config
from offboard.link.autopilot import PX4
from offboard.link.health import Health
from offboard.link.telemetry import Telemetry
from offboard.runner import RunnerSettings, VehicleAtStart, make_plan

DATA = Path(__file__).resolve().parent / "data" / "px4-sih" / "runner-at-boot"
SIH = Path(__file__).resolve().parent.parent / "configs" / "px4-sih.toml"
SYS_STATUS_PERIOD_S = 0.2  # PX4 sends SYS_STATUS at 5 Hz on both links


@dataclass
class Replay:
    """What the readiness logic said along the recording."""

    not_ready: list[tuple[float, str]]  # (arrival time, reason) for every vehicle message before ready
    ready_s: float | None
    pos_at_ready_enu_m: tuple[float, float, float] | None
    arm_acks: list[tuple[float, int]]  # (arrival time, MAV_RESULT)
    arm_sent_s: list[float]
    health: Health
    telemetry: Telemetry


def _messages():
    msgs = []
    for name in ("flight.tlog", "second-link.tlog"):
        log = mavutil.mavlink_connection(str(DATA / name))
        while (m := log.recv_match()) is not None:
            msgs.append(m)
    return sorted(msgs, key=lambda m: m._timestamp)


@pytest.fixture(scope="module")
def replay() -> Replay:
    health, telemetry = Health(), Telemetry()
    r = Replay([], None, None, [], [], health, telemetry)
    for m in _messages():
        t, kind = m._timestamp, m.get_type()
        if m.get_srcSystem() != 1:  # the runner's own ARM commands
            r.arm_sent_s.append(t)
            continue
        health.handle(m, t)
        telemetry.handle(m, t)
        if kind == "COMMAND_ACK" and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            r.arm_acks.append((t, m.result))
        if r.ready_s is None:
            verdict = health.readiness(ardupilot=False)
            if verdict.ready:
                st = telemetry.snapshot()
                assert st is not None
                r.ready_s, r.pos_at_ready_enu_m = t, st.pos_enu_m
            else:
                r.not_ready.append((t, verdict.reason))
    return r


def test_not_ready_with_px4s_reason_until_px4_accepts_arm(replay):
    rejected = [t for t, res in replay.arm_acks if res == mav.MAV_RESULT_TEMPORARILY_REJECTED]
    accepted = [t for t, res in replay.arm_acks if res == mav.MAV_RESULT_ACCEPTED]
    assert len(rejected) == 3 and len(accepted) == 1 and len(replay.arm_sent_s) == 4
    assert replay.ready_s is not None
    # every ARM PX4 refused was sent while the readiness logic said "not ready": we would not send them
    assert all(t < replay.ready_s for t in replay.arm_sent_s[:3]) and all(t < replay.ready_s for t in rejected)
    # "ready" comes with the first SYS_STATUS after PX4 accepted ARM (its pre-arm bit; 16 ms later here)
    assert 0.0 < replay.ready_s - accepted[0] <= SYS_STATUS_PERIOD_S
    reasons = [why for _, why in replay.not_ready]
    assert all(why for why in reasons)
    n_before = reasons.index(next(why for why in reasons if why != "no SYS_STATUS yet"))
    assert n_before > 0  # ODOMETRY came first
    assert all("pre-arm checks failing (SYS_STATUS)" in why for why in reasons[n_before:])
    # while EKF2 was still aligning, the estimator's own flags said what was missing
    assert any("ESTIMATOR_STATUS flags 0x400 lack ESTIMATOR_ATTITUDE" in why for why in reasons)
    assert any("flags 0xe5 lack ESTIMATOR_VELOCITY_HORIZ, ESTIMATOR_POS_HORIZ_REL" in why for why in reasons)
    assert "ESTIMATOR_STATUS" not in reasons[-1]  # at the end only the pre-arm check itself (flags 0x3ff)


def test_the_estimator_resets_all_came_before_ready(replay):
    resets = replay.health.resets
    assert [r.detail.split()[-1] for r in resets] == ["5", "7", "8", "11"]
    assert all(r.rx_s < replay.ready_s for r in resets)


def test_anchoring_at_ready_avoids_the_recorded_failsafe(replay):
    """Anchored at connection (z = +1.85 m) the first cycle was 2.4 m below the take-off point; at
    the moment PX4 can arm the estimate has converged to where it armed, and the plan made there
    holds the armed vehicle well inside its bounds."""
    assert replay.pos_at_ready_enu_m is not None
    z_ready = replay.pos_at_ready_enu_m[2]
    z_failsafe = 1.846543312072754 - 2.408158302307129  # the recorded origin + the recorded error
    assert z_ready == pytest.approx(z_failsafe, abs=0.05)
    assert 1.846543312072754 - z_ready > 2.0  # the unconverged anchor was 2.4 m off
    cfg = config.load(SIH, "hover")
    s = RunnerSettings.from_config(cfg)
    landed = replay.telemetry.status.landed_state
    assert landed == mav.MAV_LANDED_STATE_ON_GROUND
    at = VehicleAtStart(replay.pos_at_ready_enu_m, 0.0, False, 0, landed, None)
    plan = make_plan(cfg, s, PX4, at)
    assert plan.transfer is not None
    start = plan.start_scenario_enu_m
    b = plan.transfer.params.bounds
    for i in range(3):
        assert b.lower_m[i] + 0.4 < start[i] < b.upper_m[i] - 0.4
