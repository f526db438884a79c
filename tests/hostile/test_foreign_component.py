"""Hostile or confused peers (issue 17, item 2): another component of the vehicle's system.

A companion computer's visual odometry (system 1, component 197, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)
behind a router that merges it into the vehicle's UDP stream: its ODOMETRY was taken as the
vehicle's state (exit 5, "x 49.9 m out of bounds"). Only the autopilot component (pinned at its
heartbeat) speaks for the vehicle: every other component's message is dropped and counted
(`foreign_component_dropped`). Loopback only; the injected frames are built with pymavlink's encoder,
the proxy forwards bytes (runner_support.HookProxy).
"""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from runner_support import LOOPBACK, MSG_ODOMETRY, MSG_SET_ATTITUDE_TARGET, PAPER, HookProxy, frames_of, wait_until

from offboard.config import loading as config
from offboard.link.connection import Connection
from offboard.link.endpoint import parse_endpoint
from sim.testing import free_port

pytestmark = pytest.mark.timeout(120)

COMPANION = mav.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY  # 197
FAR_NORTH_M = 50.0


def _odometry(t_usec: int, north_m: float):
    nan21 = [math.nan] * 21
    return mav.MAVLink_odometry_message(
        t_usec, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, north_m, 0, -1, [1, 0, 0, 0], *[0] * 6, nan21, nan21
    )


def companion_frames(vehicle_t_usec: int) -> list[bytes]:
    """What the companion says, stamped just after the vehicle's newest ODOMETRY (so that, taken as
    the vehicle's, each would be its newest sample): a far-away ODOMETRY and LOCAL_POSITION_NED,
    a landed state, and its own heartbeat claiming an autopilot."""
    c = mav.MAVLink(None, 1, COMPANION)
    t_ms = vehicle_t_usec // 1000 + 1
    msgs = [
        _odometry(vehicle_t_usec + 1, FAR_NORTH_M),
        mav.MAVLink_local_position_ned_message(t_ms, FAR_NORTH_M, 0, -1, 0, 0, 0),
        mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, mav.MAV_LANDED_STATE_ON_GROUND),
        mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_GENERIC, 0, 0, mav.MAV_STATE_ACTIVE, 3
        ),
    ]
    return [m.pack(c) for m in msgs]


class Companion:
    """The proxy's hooks: after each datagram of the vehicle's that carries ODOMETRY, while our
    setpoints number FROM..UNTIL (the scenario is flying, and well before its end), the companion's
    frames, each its own datagram from the vehicle's address."""

    FROM, UNTIL = 150, 400

    def __init__(self):
        self.proxy: HookProxy | None = None
        self.setpoints = 0
        self.injected = 0

    def from_vehicle(self, data: bytes) -> list[bytes]:
        if not self.FROM <= self.setpoints <= self.UNTIL:
            return [data]
        for msgid, payload, *_ in frames_of(data):
            if msgid == MSG_ODOMETRY:
                (t_usec,) = struct.unpack_from("<Q", payload + bytes(8), 0)
                assert self.proxy is not None
                self.proxy.inject_to_runner(data)
                for frame in companion_frames(t_usec):
                    self.proxy.inject_to_runner(frame)
                    self.injected += 1
                return []
        return [data]

    def from_runner(self, data: bytes) -> list[bytes]:
        self.setpoints += sum(1 for msgid, *_ in frames_of(data) if msgid == MSG_SET_ATTITUDE_TARGET)
        return [data]


def test_a_companions_odometry_through_the_vehicles_router_does_not_fly_us():
    """Lockstep, PX4 personality, the paper's `best` for 6 s. Before the fix the companion's
    ODOMETRY 50 m north was the state: failsafe, x out of bounds. Measured: 1004 frames injected,
    all dropped; the largest tracking error after 3 s 0.35 mm, as in a flight without them (0.31 to
    0.35 mm); Table 2's largest |x| 2.000 m both ways."""
    from offboard.link.link import Link
    from offboard.records.flight_log import metrics_of
    from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
    from sim.vehicle_process import SimVehicle

    cfg = config.load(PAPER, "best")
    port = free_port()
    hooks = Companion()
    with (
        HookProxy(port, hooks.from_vehicle, hooks.from_runner) as proxy,
        SimVehicle("px4", PAPER, "best", spawn="hover", udp_target_port=proxy.vehicle_side_port),
    ):
        hooks.proxy = proxy
        link = Link(parse_endpoint(f"udpin:{LOOPBACK}:{port}"))
        try:
            settings = RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=6.0)
            result = Runner(cfg, settings, link).run()
        finally:
            link.close()
    assert result.outcome is Outcome.COMPLETED, result.reason
    assert hooks.injected >= 4 * 100  # ODOMETRY at 100 Hz for >= 1 s of the flight
    assert result.info["link_counters"]["foreign_component_dropped"] == hooks.injected  # each one, counted
    assert result.info["link_counters"]["foreign_source_dropped"] == 0  # from the vehicle's address
    m, rec, scn = metrics_of(result, cfg)
    assert not m["bound_violation"] and max(m["max_abs_position_m"]) < 2.2  # never 50 m off
    err_m = np.sqrt(sum((scn.column(a) - scn.column(a + "_d")) ** 2 for a in "xyz"))
    assert err_m[scn.column("t") > 3.0].max() < 1e-3  # the real figure: 0.35 mm with or without
    assert any("component 197" in e.text and "only the autopilot" in e.text for e in result.events)


def test_the_first_autopilot_heartbeat_pins_the_component_and_a_companion_cannot_take_it():
    """A companion heartbeat (ONBOARD_CONTROLLER, even claiming MAV_AUTOPILOT_GENERIC) before the
    autopilot's does not become the target; messages before the autopilot's heartbeat are nobody's."""
    port = free_port()
    link = Connection(parse_endpoint(f"udpin:{LOOPBACK}:{port}"))
    link.open()
    seen: list[str] = []
    link.subscribe(lambda m, _rx: seen.append(f"{m.get_srcComponent()}:{m.get_type()}"), "ODOMETRY", "HEARTBEAT")
    router = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    router.bind((LOOPBACK, 0))
    autopilot = mav.MAVLink(None, 1, mav.MAV_COMP_ID_AUTOPILOT1)
    try:
        for frame in companion_frames(5_000_000):
            router.sendto(frame, (LOOPBACK, port))
        router.sendto(_odometry(4_000_000, 1.0).pack(autopilot), (LOOPBACK, port))  # before its heartbeat
        time.sleep(0.05)
        link.receive(0.05)
        assert link.vehicle is None and link.target_system == 0 and seen == []
        hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
        router.sendto(hb.pack(autopilot), (LOOPBACK, port))
        assert wait_until(lambda: link.receive(0.02) >= 0 and link.vehicle is not None, 3.0)
        assert (link.target_system, link.target_component) == (1, mav.MAV_COMP_ID_AUTOPILOT1)
        for frame in companion_frames(6_000_000):
            router.sendto(frame, (LOOPBACK, port))
        router.sendto(_odometry(6_000_000, 1.0).pack(autopilot), (LOOPBACK, port))
        assert wait_until(lambda: link.receive(0.02) >= 0 and "1:ODOMETRY" in seen, 3.0)
        assert seen == ["1:HEARTBEAT", "1:ODOMETRY"]
        assert link.counters.foreign_component_dropped == 4
    finally:
        router.close()
        link.close()
