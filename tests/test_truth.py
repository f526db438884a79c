"""The simulator's ground truth: its conversion into the estimate's frame (offboard.link.truth), the
simulated vehicle offering the same truth message as the autopilot it imitates, and the runner
recording it (or flying on without it when the vehicle refuses)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import loading as config
from offboard.config.default_path import DEFAULT_CONFIG
from offboard.conversions import frames
from offboard.link.endpoint import parse_endpoint
from offboard.link.link import Link
from offboard.link.truth import GroundTruth, local_ned_of, truth_geodetic
from offboard.records.flight_log import metrics_of
from offboard.records.metrics import truth_metrics
from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
from sim.personality_ardupilot import ArduPilotPersonality
from sim.testing import VehicleThread, command_ack, wait_heartbeat, wait_msg

pytestmark = pytest.mark.timeout(90)

HOME_E7 = (473977420, 85455940, 488000)  # lat, lon 1e-7 deg, alt mm


def _home(x=0.0, y=0.0, z=0.0):
    return SimpleNamespace(latitude=HOME_E7[0], longitude=HOME_E7[1], altitude=HOME_E7[2], x=x, y=y, z=z)


def _hil(north_m: float, east_m: float, up_m: float):
    lat, lon, alt = frames.geodetic_from_ned((north_m, east_m, -up_m), HOME_E7[0] * 1e-7, HOME_E7[1] * 1e-7, 488.0)
    return SimpleNamespace(
        get_type=lambda: "HIL_STATE_QUATERNION", lat=round(lat * 1e7), lon=round(lon * 1e7), alt=round(alt * 1e3)
    )


def test_truth_goes_into_the_local_frame_through_home_and_is_interpolated_by_receive_time():
    gt = GroundTruth()
    gt.handle("HIL_STATE_QUATERNION", _hil(1.0, 2.0, 3.0), 0.0)
    assert gt.enu_at(0.0) is None  # no HOME_POSITION yet: no frame to put it in
    gt.handle("HOME_POSITION", _home(x=-0.5, y=0.25, z=0.1), 0.0)  # home's own local position
    gt.handle("HIL_STATE_QUATERNION", _hil(1.0, 2.0, 3.0), 1.0)
    gt.handle("HIL_STATE_QUATERNION", _hil(2.0, 4.0, 3.0), 1.02)
    east, north, up = gt.enu_at(1.01)
    # 1e-7 deg of latitude is 11 mm: the message's own resolution
    assert (east, north, up) == pytest.approx((3.0 + 0.25, 1.5 - 0.5, 3.0 - 0.1), abs=0.012)
    assert gt.enu_at(1.02 + 0.05) == gt.enu_at(1.02)  # the newest, never extrapolated
    assert gt.enu_at(1.02 + 0.2) is None  # too old to stand for the state
    assert gt.kind == "HIL_STATE_QUATERNION" and gt.samples == 2


def test_sim_state_and_hil_state_quaternion_units():
    sim_state = SimpleNamespace(get_type=lambda: "SIM_STATE", lat_int=-353632610, lon_int=1491652299, alt=584.09)
    assert truth_geodetic(sim_state) == pytest.approx((-35.363261, 149.1652299, 584.09))
    hil = SimpleNamespace(get_type=lambda: "HIL_STATE_QUATERNION", lat=473977432, lon=85455942, alt=489399)
    assert truth_geodetic(hil) == pytest.approx((47.3977432, 8.5455942, 489.399))
    pair = (47.3977429, 8.5455932, 488.921, -0.2305, -0.0247, 0.0675)  # a recorded PX4 HOME_POSITION
    n, e, d = local_ned_of(truth_geodetic(hil), pair)
    assert (n, e, d) == pytest.approx((-0.2305 + 0.0334, -0.0247 + 0.0754, 0.0675 - 0.478), abs=2e-3)


@pytest.mark.parametrize(
    "personality, offered, refused",
    [
        ("px4", mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mav.MAVLINK_MSG_ID_SIM_STATE),
        ("ardupilot", mav.MAVLINK_MSG_ID_SIM_STATE, mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION),
    ],
)
def test_the_simulated_vehicle_offers_its_autopilots_truth_message(personality, offered, refused):
    with VehicleThread(personality, spawn="hover") as vt:
        c = vt.client
        wait_heartbeat(c)
        assert command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, refused, 20000).result == mav.MAV_RESULT_DENIED
        assert command_ack(c, mav.MAV_CMD_REQUEST_MESSAGE, refused).result == mav.MAV_RESULT_DENIED
        for mid in (offered, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            assert command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 20000).result == mav.MAV_RESULT_ACCEPTED
        assert command_ack(c, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION).result == 0
        home = wait_msg(c, "HOME_POSITION")
        truth = wait_msg(c, mav.mavlink_map[offered].msgname)
        lpn = wait_msg(c, "LOCAL_POSITION_NED")
        if personality == "px4":
            assert truth.time_usec == 0  # as PX4 SIH sends it
        gt = GroundTruth()
        gt.handle("HOME_POSITION", home, 0.0)
        gt.handle(truth.get_type(), truth, 0.0)
        # hovering: the truth message and the estimate (the true state today) agree to the
        # message's resolution (1e-7 deg: 11 mm of latitude)
        assert math.dist(gt.enu_at(0.0), frames.enu_from_ned((lpn.x, lpn.y, lpn.z))) < 0.012


def _fly(cfg, connect: str, duration_s: float):
    link = Link(parse_endpoint(connect))
    try:
        return Runner(cfg, RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=duration_s), link).run()
    finally:
        link.close()


def test_a_flight_records_the_truth_and_its_figures_are_consistent():
    """The ArduPilot personality's SIM_STATE beside its estimate: the simulated estimate is the
    true state, so the estimate's own error is the truth message's resolution (a few mm)."""
    cfg = config.load(DEFAULT_CONFIG, "best")
    with VehicleThread("ardupilot", spawn="hover", lockstep=True, connect=False) as vt:
        result = _fly(cfg, f"tcp:127.0.0.1:{vt.port}", 12.0)
    assert result.outcome is Outcome.COMPLETED, result.reason
    _, _, scn = metrics_of(result, cfg)
    truth = np.stack([scn.column(c) for c in ("x_true", "y_true", "z_true")], axis=1)
    assert np.isfinite(truth).all()
    t = truth_metrics(scn)
    assert t is not None and t["truth_rows"] == t["rows"] > 100
    assert t["estimate_error_rms_m"] < 0.006  # 1e-7 deg quantization: ~3 mm north, ~2.6 mm east
    assert t["estimate_error_rms_axes_m"][2] < 0.001  # altitude in m as a float
    assert abs(t["rms_vs_truth_m"] - t["rms_vs_estimate_m"]) <= t["estimate_error_rms_m"] + 1e-9
    assert any("requested SIM_STATE" in e.text for e in result.events)


def test_a_vehicle_without_truth_is_flown_as_before_with_nan_columns(monkeypatch):
    monkeypatch.setattr(ArduPilotPersonality, "truth_messages", frozenset())  # a real vehicle: refused
    cfg = config.load(DEFAULT_CONFIG, "best")
    with VehicleThread("ardupilot", spawn="hover", lockstep=True, connect=False) as vt:
        result = _fly(cfg, f"tcp:127.0.0.1:{vt.port}", 11.0)
    assert result.outcome is Outcome.COMPLETED, result.reason
    m, _, scn = metrics_of(result, cfg)
    assert np.isnan(scn.column("x_true")).all() and truth_metrics(scn) is None
    assert m["rms_position_error_m"] < 1e-3  # the flight itself is unchanged (~0.1 mm)
