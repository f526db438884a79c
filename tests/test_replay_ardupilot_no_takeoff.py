"""The recorded `offboard fly --baseline position` on a real ArduCopter SITL (4.7.0-dev) that never
left the ground, and the simulated ArduPilot given the same command sequence.

tests/data/ardupilot-sitl/baseline-no-takeoff/ holds that flight's offboard link trimmed
(tests/data/trim_takeoff_tlog.py: both directions' HEARTBEAT, commands and ACKs, STATUSTEXT,
EXTENDED_SYS_STATE, LOCAL_POSITION_NED, our SET_POSITION_TARGET_LOCAL_NED, SIM_STATE at 10 Hz,
from 1 s before our first target) and its console.txt and summary.json. The runner of that day
engaged GUIDED, ARM, MAV_CMD_NAV_TAKEOFF (3 m), all accepted, and streamed the transfer's position
targets from the cycle the TAKEOFF went out: ArduPilot switched GUIDED from its take-off sub-mode
to position control, which on the ground only keeps the motors at idle (mode_guided.cpp
posvelaccel_control_run: make_safe_ground_handling() while is_disarmed_or_landed()), reported
ON_GROUND throughout and disarmed the vehicle DISARM_DELAY (10 s) after arming.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import loading as config
from offboard.link.modes import CopterMode
from sim.server_socket import SocketSpec, Transport
from sim.testing import free_port
from sim.vehicle import Vehicle, VehicleOptions

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data" / "ardupilot-sitl" / "baseline-no-takeoff"
ARDU = ROOT / "configs" / "ardupilot-sitl.toml"
VEHICLE = 1  # ArduPilot's system id; the runner of that day was 245


@dataclass
class Recording:
    """The recorded link, in arrival order."""

    ours: list = field(default_factory=list)  # what the runner sent
    vehicle: list = field(default_factory=list)  # what ArduPilot sent

    def after(self, t_s: float, kind: str, source: list) -> list:
        return [m for m in source if m._timestamp > t_s and m.get_type() == kind]


@pytest.fixture(scope="module")
def rec() -> Recording:
    r = Recording()
    log = mavutil.mavlink_connection(str(DATA / "flight.tlog"))
    while (m := log.recv_match()) is not None:
        (r.vehicle if m.get_srcSystem() == VEHICLE else r.ours).append(m)
    return r


def _command(rec: Recording, command: int):
    sent = next(m for m in rec.ours if m.get_type() == "COMMAND_LONG" and m.command == command)
    ack = next(m for m in rec.after(sent._timestamp, "COMMAND_ACK", rec.vehicle) if m.command == command)
    return sent, ack


def test_the_takeoff_was_accepted_after_guided_and_arm(rec):
    mode, mode_ack = _command(rec, mav.MAV_CMD_DO_SET_MODE)
    arm, arm_ack = _command(rec, mav.MAV_CMD_COMPONENT_ARM_DISARM)
    takeoff, takeoff_ack = _command(rec, mav.MAV_CMD_NAV_TAKEOFF)
    assert mode.param2 == CopterMode.GUIDED and arm.param1 == 1 and takeoff.param7 == pytest.approx(3.0)
    assert mode._timestamp < arm._timestamp < takeoff._timestamp
    assert mode_ack.result == arm_ack.result == takeoff_ack.result == mav.MAV_RESULT_ACCEPTED


def test_position_targets_streamed_while_the_vehicle_stayed_on_the_ground_until_ardupilot_disarmed_it(rec):
    _, takeoff_ack = _command(rec, mav.MAV_CMD_NAV_TAKEOFF)
    t_ack = takeoff_ack._timestamp
    targets = rec.after(t_ack, "SET_POSITION_TARGET_LOCAL_NED", rec.ours)
    assert len(targets) > 900  # ~10 s at 100 Hz, from the cycle the TAKEOFF was sent
    assert targets[0]._timestamp - t_ack < 0.02
    assert min(t.z for t in targets) < -2.9  # the transfer asked for up to 3 m above the ground
    landed = {m.landed_state for m in rec.after(t_ack, "EXTENDED_SYS_STATE", rec.vehicle)}
    assert landed == {mav.MAV_LANDED_STATE_ON_GROUND}
    heights = [-m.z for m in rec.after(t_ack, "LOCAL_POSITION_NED", rec.vehicle)]
    assert len(heights) > 900 and max(heights) - min(heights) < 0.05
    truth_alt_m = [m.alt for m in rec.after(t_ack, "SIM_STATE", rec.vehicle)]
    assert max(truth_alt_m) - min(truth_alt_m) < 0.05  # the simulator's truth: it never lifted
    texts = {m.text: m._timestamp for m in rec.vehicle if m.get_type() == "STATUSTEXT"}
    assert texts["Disarming motors"] - texts["Arming motors"] == pytest.approx(10.0, abs=0.1)  # DISARM_DELAY
    modes = {m.custom_mode for m in rec.after(t_ack, "HEARTBEAT", rec.vehicle)}
    assert modes == {CopterMode.GUIDED}  # nobody switched it: it was disarmed in GUIDED
    summary = json.loads((DATA / "summary.json").read_text())
    assert summary["outcome"] == "failsafe" and summary["failsafe"]["detail"] == "vehicle disarmed"
    assert summary["baseline"] == "position" and summary["scenario_cycles"] == 0


def test_the_simulated_ardupilot_given_the_same_commands_also_stays_on_the_ground(rec):
    """Our commands of that day replayed into the simulated ArduPilot at their recorded times (one
    10 ms period per step): accepted as the real one accepted them, and the same outcome."""
    opts = VehicleOptions(
        personality="ardupilot", server_socket=SocketSpec(Transport.UDP, ("127.0.0.1", 0), ("127.0.0.1", free_port()))
    )
    v = Vehicle(config.load(ARDU), opts).start()
    acks: list[tuple[int, int]] = []
    v.ack = lambda command, result, src: acks.append((command, result))  # type: ignore[method-assign]
    try:
        t0 = rec.ours[0]._timestamp
        pending = list(rec.ours)
        landed_states, heights = set(), []
        while pending or v.armed:
            while pending and pending[0]._timestamp - t0 <= v.sim_time_s:
                v.handle(pending.pop(0))
            v.step()
            if v.armed:
                landed_states.add(v.landed_state)
                heights.append(v.pos_enu_m[2])
            assert v.sim_time_s < 30.0
        wanted = (mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF)
        assert [(c, r) for c, r in acks if c in wanted] == [(c, mav.MAV_RESULT_ACCEPTED) for c in wanted]
        assert v.counters["setpoint_accepted"] > 900  # the targets were taken, as ArduPilot takes them
        assert landed_states == {mav.MAV_LANDED_STATE_ON_GROUND}
        assert max(heights) == v.ground_z_enu_m  # never lifted
        assert v.custom_mode == CopterMode.GUIDED and not v.armed
        assert (v.disarmed_at_us - v.armed_at_us) * 1e-6 == pytest.approx(10.0, abs=0.02)  # as the real one
    finally:
        v.close()
