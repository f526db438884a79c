"""Hostile peers (issue 17, item 1): a forged frame must not poison a signed stream's replay window.

pymavlink records a signed frame's timestamp as its stream's newest before it checks the signature:
frames with a stream's (link id, system, component), a wrong signature and a timestamp near 2^48
made every genuine frame of the stream a "replay" from then on (a signed flight ended, exit 5: the
vehicle's telemetry, or our setpoints, refused). One frame per link id (256) needs no knowledge of
the link id. Both ends are tried: our link (offboard.link.connection) and the simulated vehicle
(sim.server_socket), mid-flight through a proxy and on the bare stream; a genuine frame played
back is still refused. Loopback only; the forged frames are built with pymavlink's encoder and a
wrong key, the proxy forwards bytes (runner_support.HookProxy).
"""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav
from runner_support import LOOPBACK, MSG_SET_ATTITUDE_TARGET, PAPER, HookProxy, frames_of, wait_until

from offboard.config import loading as config
from offboard.link.connection import SOURCE_COMPONENT, SOURCE_SYSTEM, Connection
from offboard.link.endpoint import parse_endpoint
from offboard.link.signing import frame_timestamp, signature_valid
from sim.testing import VehicleThread, command_ack, free_port, until, wait_heartbeat, wait_msg

pytestmark = pytest.mark.timeout(120)

KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
TOP_TIMESTAMP = 2**48 - 1  # the largest 48-bit signing timestamp
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM


def forged(sysid: int, compid: int, encode) -> list[bytes]:
    """One frame per link id (0..255) with these ids, a wrong key's signature and the top timestamp."""
    out = []
    for link_id in range(256):
        codec = mav.MAVLink(None, sysid, compid)
        sg = codec.signing
        sg.secret_key, sg.sign_outgoing, sg.link_id, sg.timestamp = WRONG_KEY, True, link_id, TOP_TIMESTAMP
        out.append(encode(codec).pack(codec))
    assert all(frame_timestamp(f) == TOP_TIMESTAMP and not signature_valid(KEY, f) for f in out)
    return out


def _heartbeat(codec, mav_type=mav.MAV_TYPE_QUADROTOR, autopilot=mav.MAV_AUTOPILOT_PX4):
    return codec.heartbeat_encode(mav_type, autopilot, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, 4)


def _our_heartbeat(codec):
    return codec.heartbeat_encode(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)


# ---- mid-flight, both ends at once ------------------------------------------------------------


class Poisoner:
    """The proxy's hooks: after FORGE_AT of our setpoints (the scenario is flying), 256 forged frames
    posing as the vehicle go to the runner and 256 posing as the runner go to the vehicle; after
    REPLAY_AT, a genuine vehicle datagram recorded earlier is played back to the runner (not in the
    same burst: a full socket buffer would drop it)."""

    FORGE_AT, REPLAY_AT = 250, 300

    def __init__(self):
        self.proxy: HookProxy | None = None
        self.setpoints = 0
        self.recorded: bytes | None = None
        self.replayed_frames = 0
        self.forged = threading.Event()
        self.replayed = threading.Event()
        self.to_runner = forged(1, 1, _heartbeat)  # the vehicle's ids
        self.to_vehicle = forged(SOURCE_SYSTEM, SOURCE_COMPONENT, _our_heartbeat)

    def from_vehicle(self, data: bytes) -> list[bytes]:
        if self.recorded is None and self.setpoints > 10:
            self.recorded = data
        return [data]

    def from_runner(self, data: bytes) -> list[bytes]:
        assert self.proxy is not None
        self.setpoints += sum(1 for msgid, *_ in frames_of(data) if msgid == MSG_SET_ATTITUDE_TARGET)
        if self.setpoints >= self.REPLAY_AT and not self.replayed.is_set() and self.recorded is not None:
            self.proxy.inject_to_runner(self.recorded)
            self.replayed_frames = len(list(frames_of(self.recorded)))
            self.replayed.set()
        if self.setpoints >= self.FORGE_AT and not self.forged.is_set():
            for frame in self.to_runner:
                self.proxy.inject_to_runner(frame)
            self.forged.set()
            return [data, *self.to_vehicle]
        return [data]


def test_a_signed_flight_flies_on_through_forged_frames_at_both_ends():
    """Lockstep, PX4 personality, the paper's `best` for 5 s, signed both ways. Before the fix the
    runner's link refused every vehicle frame after the forged ones (telemetry lost: failsafe) and
    the vehicle refused every setpoint (its offboard loss)."""
    from offboard.link.link import Link
    from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
    from sim.vehicle_process import SimVehicle

    cfg = config.load(PAPER, "best")
    port = free_port()
    hooks = Poisoner()
    with (
        HookProxy(port, hooks.from_vehicle, hooks.from_runner) as proxy,
        SimVehicle(
            "px4", PAPER, "best", spawn="hover", signing_key_hex=KEY.hex(), udp_target_port=proxy.vehicle_side_port
        ),
    ):
        hooks.proxy = proxy
        link = Link(parse_endpoint(f"udpin:{LOOPBACK}:{port}"), signing_key=KEY)
        try:
            settings = RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP, duration_s=5.0)
            result = Runner(cfg, settings, link).run()
        finally:
            link.close()
    assert result.outcome is Outcome.COMPLETED, result.reason
    assert hooks.forged.is_set() and hooks.replayed.is_set()  # injected while the flight went on
    counters = result.info["link_counters"]
    assert counters["bad_signature_dropped"] >= 256  # every forged frame refused, counted
    assert counters["replayed_dropped"] >= hooks.replayed_frames  # the genuine datagram played back: refused


# ---- the bare streams -------------------------------------------------------------------------


def test_the_vehicle_keeps_its_clients_stream_after_forged_frames_and_refuses_a_replay():
    with VehicleThread("px4", signing_key=KEY, client_key=KEY) as vt:
        c, counters = vt.client, vt.vehicle.server_socket.counters
        assert wait_heartbeat(c) is not None
        frame = c.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.mav)
        c.write(frame)
        assert wait_msg(c, "COMMAND_ACK", 3.0, lambda m: m.command == ARM).result == mav.MAV_RESULT_ACCEPTED
        assert vt.vehicle.armed
        link_id = c.mav.signing.link_id
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind((LOOPBACK, 0))
        try:
            for f in forged(c.mav.srcSystem, c.mav.srcComponent, _our_heartbeat):
                raw.sendto(f, (LOOPBACK, vt.port))
            assert until(lambda: counters["rejected_bad_signature"] >= 256, 3.0)
            assert counters["rejected_replayed"] == 0
            # the client's own stream goes on: before the fix its (link_id, sysid, compid) stream
            # stood at 2^48 and this disarm went unanswered
            ack = command_ack(c, ARM, 0)
            assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED and not vt.vehicle.armed
            stream = vt.vehicle.server_socket.codec.signing.stream_timestamps[(link_id, c.mav.srcSystem, 190)]
            assert stream < 2**47  # the wall clock's timestamp, not a forger's
            raw.sendto(frame, (LOOPBACK, vt.port))  # the genuine ARM, played back
            assert until(lambda: counters["rejected_replayed"] >= 1, 2.0)
            time.sleep(0.1)
            assert not vt.vehicle.armed
        finally:
            raw.close()


def test_our_link_keeps_the_vehicles_stream_after_forged_frames_and_refuses_a_replay():
    port = free_port()
    link = Connection(parse_endpoint(f"udpin:{LOOPBACK}:{port}"), signing_key=KEY)
    link.open()
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the vehicle's address: pinned
    vehicle.bind((LOOPBACK, 0))
    codec = mav.MAVLink(None, 1, 1)
    codec.signing.secret_key, codec.signing.sign_outgoing = KEY, True
    codec.signing.timestamp = int((time.time() - 1420070400) * 1e5)

    def heartbeat(custom_mode: int) -> bytes:
        hb = codec.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, custom_mode, 4)
        return hb.pack(codec)

    try:
        first = heartbeat(1)
        vehicle.sendto(first, (LOOPBACK, port))
        assert wait_until(lambda: link.receive(0.02) >= 0 and link.vehicle is not None, 3.0)
        for f in forged(1, 1, _heartbeat):  # from the vehicle's own (pinned) address
            vehicle.sendto(f, (LOOPBACK, port))
        assert wait_until(lambda: link.receive(0.02) >= 0 and link.counters.bad_signature_dropped >= 256, 3.0)
        vehicle.sendto(heartbeat(2), (LOOPBACK, port))
        assert wait_until(lambda: link.receive(0.02) >= 0 and link.vehicle.custom_mode == 2, 3.0)
        assert link.counters.replayed_dropped == 0
        vehicle.sendto(first, (LOOPBACK, port))  # a genuine frame played back
        assert wait_until(lambda: link.receive(0.02) >= 0 and link.counters.replayed_dropped == 1, 3.0)
        assert link.vehicle.custom_mode == 2
    finally:
        vehicle.close()
        link.close()
