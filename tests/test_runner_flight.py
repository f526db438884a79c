"""Whole flights of the runner against the simulated vehicle (its own process on loopback, lockstep):
the ArduPilot personality, a take-off from the ground with the PX4 SIH config, PX4 already in
OFFBOARD while disarmed, and a vehicle that refuses to arm. The paper-scenario agreement with the
in-process study is in test_cli_runner.py (through `offboard sim`)."""

from __future__ import annotations

import numpy as np
import pytest
from runner_support import ROOT, FaultProxy, assert_scenario_flown, wait_until

from offboard.config import loading as config
from offboard.link.endpoint import parse_endpoint
from offboard.link.link import Link
from offboard.link.mav import mavlink
from offboard.link.modes import PX4_LAND, PX4_OFFBOARD, px4_split_custom_mode
from offboard.records.flight_log import metrics_of
from offboard.records.metrics import truth_metrics
from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
from sim.vehicle_process import SimVehicle, free_port

pytestmark = pytest.mark.timeout(120)
M = mavlink()
SIH = ROOT / "configs" / "px4-sih.toml"
ARDU = ROOT / "configs" / "ardupilot-sitl.toml"


def fly(cfg, connect, duration_s=None, pacing=Pacing.LOCKSTEP):
    link = Link(parse_endpoint(connect))
    try:
        return Runner(cfg, RunnerSettings.from_config(cfg, pacing=pacing, duration_s=duration_s), link).run()
    finally:
        link.close()


def test_ardupilot_personality_paper_scenario():
    cfg = config.load(ROOT / "configs" / "paper.toml", "best")
    with SimVehicle("ardupilot", cfg.path, "best", spawn="hover", lockstep=True) as v:
        result = fly(cfg, v.connect, duration_s=20.0)
    assert result.outcome is Outcome.COMPLETED, result.reason
    assert result.autopilot == "ArduPilot"
    texts = [e.text for e in result.events]
    assert any("GUID_OPTIONS 0 -> 8" in t and "confirmed" in t for t in texts)
    assert any("no pre-stream" in t for t in texts)  # ArduPilot applies setpoints in GUIDED already
    assert any("SET_MODE GUIDED_NOGPS accepted" in t for t in texts)
    assert any("vehicle in GUIDED" in t for t in texts) and any("GUID_OPTIONS restored to 0" in t for t in texts)
    m, rec, scn = metrics_of(result, cfg)
    assert_scenario_flown(scn, 20.0, 100.0)
    assert not m["bound_violation"] and m["settling_time_s"] < 1.5
    assert max(abs(e) for e in m["steady_state_error_m"]) < 1e-3  # ~0.1 mm, as in-process
    assert result.info["telemetry_source"] == "local_position_ned+attitude_quaternion"


def test_px4_sih_takes_off_from_the_ground_and_lands():
    cfg = config.load(SIH, "figure-eight")
    with SimVehicle("px4", SIH, "figure-eight", spawn="ground", lockstep=True) as v:
        result = fly(cfg, v.connect, duration_s=15.0)
    assert result.outcome is Outcome.COMPLETED, result.reason
    texts = " | ".join(e.text for e in result.events)
    assert "landed: take-off point" in texts and "sent ARM" in texts and "SET_MODE OFFBOARD accepted" in texts
    assert "landed and disarmed" in texts
    m, rec, scn = metrics_of(result, cfg)
    phase = rec.column("phase")
    z = rec.column("z")
    assert (phase == 0).any() and (phase == 2).any()  # a take-off transfer, then the scenario
    assert z[0] == pytest.approx(0.0, abs=0.05)  # the take-off point is the origin
    assert abs(scn.column("z")[0] - 2.0) < cfg.tables["runner"]["settle_tolerance_m"] + 0.01
    assert not m["bound_violation"]
    assert m["rms_position_error_m"] < 0.05
    # the hover thrust came from the vehicle (MPC_THR_HOVER), and it is the true one
    assert result.info["hover_thrust_source"] == "MPC_THR_HOVER"
    assert result.info["hover_thrust_norm"] == pytest.approx(1.0 * 9.80665 / 20.0, rel=1e-6)
    thrust = scn.column("thrust_norm")
    assert 0.45 < float(np.median(thrust)) < 0.53
    # so there is no hover-thrust error left to learn in z (with MPC_THR_HOVER 0.50 against the true
    # 0.49 the estimate settled at the 2 %: +0.2 m/s^2)
    assert float(scn.column("d_hat_p_z")[-1]) == pytest.approx(0.0, abs=0.03)
    # the PX4 personality's HIL_STATE_QUATERNION recorded beside the estimate (which is the truth
    # today): they differ by the message's 1e-7 deg resolution only
    truth = truth_metrics(scn)
    assert truth is not None and truth["truth_rows"] == truth["rows"]
    assert truth["estimate_error_rms_m"] < 0.006


def _mode_command(custom_mode: int) -> bytes:
    gcs = M.MAVLink(None, srcSystem=250, srcComponent=190)
    main, sub = px4_split_custom_mode(custom_mode)
    return gcs.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0).pack(gcs)


def _vehicle_through_proxy(cfg_path, custom_mode):
    """The PX4 vehicle on the ground, switched to `custom_mode` by another client first."""
    port = free_port()
    proxy = FaultProxy(port).__enter__()
    v = SimVehicle("px4", cfg_path, "hover", spawn="ground", lockstep=True, udp_target_port=proxy.vehicle_side_port)
    v.start()
    assert wait_until(lambda: proxy.vehicle_addr is not None, 5.0)
    proxy.inject_to_vehicle(_mode_command(custom_mode))
    assert wait_until(lambda: custom_mode in proxy.modes_after(0.0), 3.0)
    return proxy, v, f"udpin:127.0.0.1:{port}"


def test_px4_in_offboard_while_disarmed_arms_once_setpoints_flow():
    # PX4 accepts OFFBOARD while disarmed with no stream, then refuses to arm until setpoints flow
    cfg = config.load(SIH, "hover")
    proxy, v, url = _vehicle_through_proxy(SIH, PX4_OFFBOARD)
    try:
        result = fly(cfg, url, duration_s=3.0)
    finally:
        v.stop()
        proxy.__exit__(None, None, None)
    assert result.outcome is Outcome.COMPLETED, result.reason
    texts = [e.text for e in result.events]
    assert any("before arming" in t for t in texts)  # pre-streamed, then armed; no mode switch needed
    assert any(t == "sent ARM" for t in texts) and not any("sent SET_MODE OFFBOARD" in t for t in texts)


def test_a_refusal_to_arm_ends_with_the_vehicles_reason(tmp_path):
    cfg = config.load(SIH, "hover")
    proxy, v, url = _vehicle_through_proxy(SIH, PX4_LAND)
    try:
        result = fly(cfg, url, duration_s=3.0)
    finally:
        v.stop()
        proxy.__exit__(None, None, None)
    assert result.outcome is Outcome.REFUSED and result.exit_code == 4
    assert result.reason.startswith("vehicle refused to arm: ARM: TEMPORARILY_REJECTED")
    assert "not allowed in Land mode" in result.reason
    assert not result.rows and proxy.setpoints  # it streamed (pre-stream) but never flew
