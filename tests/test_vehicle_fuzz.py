"""Malformed input for a bounded time: random bytes, bad CRCs, truncated and oversized frames,
unknown message ids, wrong targets, NaN fields, non-unit quaternions, and well-formed frames of
every message type with random payloads. The vehicle counts and ignores all of it, never raises,
keeps its heartbeat and answers a valid command afterwards. Loopback only, bounded in time."""

from __future__ import annotations

import math
import random
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from sim.testing import VehicleThread, command_ack, drain, latest, wait_heartbeat

pytestmark = pytest.mark.timeout(90)

FUZZ_SECONDS = 2.5


def frame(
    msg_id: int, payload: bytes, crc_extra: int | None, seq: int = 0, sysid: int = 255, compid: int = 190
) -> bytes:
    """A MAVLink 2 frame with a correct CRC (for crc_extra None, a CRC from a made-up extra)."""
    header = bytes([0xFD, len(payload), 0, 0, seq & 0xFF, sysid, compid]) + struct.pack("<I", msg_id)[:3]
    crc = mavutil.x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra if crc_extra is not None else 0x5A]))
    return header + payload + struct.pack("<H", crc.crc)


def malformed_frames(rng: random.Random, codec):
    """An endless supply of bad input, one frame (or datagram) at a time."""
    types = [cls for cls in mav.mavlink_map.values()]
    nan = float("nan")
    valid = [
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [nan, 0, 0, 0], 0, 0, 0, 0.5),
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], nan, 0, 0, 0.5),
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, nan),
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [2, 0, 0, 0], 0, 0, 0, 0.5),
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [0, 0, 0, 0], 0, 0, 0, 0.5),
        mav.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 1e30, -1e30, 1e30, 0.5),
        mav.MAVLink_set_attitude_target_message(0, 9, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.9),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, nan, 0, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, nan, 1e30, -5, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, nan, nan, 0, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, -1e20, 0, 0, 0, 0, 0, 0),
        mav.MAVLink_command_long_message(5, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0),
        mav.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", nan, mav.MAV_PARAM_TYPE_REAL32),
        mav.MAVLink_param_request_read_message(1, 1, b"\xff\xfe", 30000),
    ]
    while True:
        kind = rng.randrange(9)
        if kind == 0:  # random bytes
            yield bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        elif kind == 1:  # a valid frame with a flipped bit (bad CRC or worse)
            buf = bytearray(rng.choice(valid).pack(codec))
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
            yield bytes(buf)
        elif kind == 2:  # truncated
            buf = rng.choice(valid).pack(codec)
            yield buf[: rng.randrange(1, len(buf))]
        elif kind == 3:  # oversized: the length byte promises more than there is, or junk appended
            buf = bytearray(rng.choice(valid).pack(codec))
            if rng.random() < 0.5:
                buf[1] = 255
                yield bytes(buf)
            else:
                yield bytes(buf) + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
        elif kind == 4:  # unknown message id with a plausible CRC
            yield frame(
                rng.randrange(20000, 1 << 24), bytes(rng.randrange(256) for _ in range(rng.randrange(0, 60))), None
            )
        elif kind == 5:  # NaN fields, non-unit quaternions, wrong targets
            yield rng.choice(valid).pack(codec)
        else:  # a well-formed frame of any known type with a random payload (random field values)
            cls = rng.choice(types)
            unpacker = getattr(cls, "unpacker", None)
            n = unpacker.size if unpacker is not None else 0
            payload = bytes(rng.randrange(256) for _ in range(n))
            yield frame(cls.id, payload.rstrip(b"\x00") or b"\x00", cls.crc_extra, rng.randrange(256))


def _run_fuzz(vt, send):
    v = vt.vehicle
    rng = random.Random(1234)
    codec = mav.MAVLink(None, 255, 190)
    gen = malformed_frames(rng, codec)
    beats = 0
    t_end = time.monotonic() + FUZZ_SECONDS
    sent = 0
    while time.monotonic() < t_end:
        for _ in range(20):
            send(next(gen))
            sent += 1
        m = vt.client.recv_match(type="HEARTBEAT", blocking=False)
        beats += m is not None
        time.sleep(0.002)
    assert sent > 1000
    assert vt.is_alive()
    assert v.counters["handler_error"] == 0, v.counters
    assert v.server_socket.counters["decode_exception"] == 0
    ep = v.server_socket.counters
    assert ep["bad_data"] > 100 and ep["unknown_id"] > 50
    assert v.counters["setpoint_non_finite"] > 0 and v.counters["wrong_target"] > 0
    assert v.counters["setpoint_non_unit_quaternion"] > 0
    assert v.counters["non_finite_state"] == 0
    return beats


def _settle(conn, quiet_s: float = 0.5, limit_s: float = 15.0) -> None:
    """Read until the vehicle has answered the fuzz's own commands (no COMMAND_ACK for quiet_s): on
    a loaded machine it is still working through its socket's backlog after the fuzz stops, and a
    late DENIED for a fuzzed REQUEST_MESSAGE would pass for the answer to ours."""
    deadline = time.monotonic() + limit_s
    quiet_until = time.monotonic() + quiet_s
    while time.monotonic() < min(quiet_until, deadline):
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.05)
        if m is not None:
            quiet_until = time.monotonic() + quiet_s


def test_fuzz_px4_over_udp_keeps_heartbeat_and_answers_afterwards():
    with VehicleThread("px4", speed_up=2.0) as vt:
        c = vt.client
        assert wait_heartbeat(c) is not None
        sock = c.port
        addr = ("127.0.0.1", vt.port)
        beats = _run_fuzz(vt, lambda b: sock.sendto(b, addr))
        assert beats >= 2  # 1 Hz of simulated time at x2 over 2.5 s, read between bursts
        _settle(c)
        drain(c)
        hb = wait_heartbeat(c, 3.0)
        assert hb is not None and hb.autopilot == mav.MAV_AUTOPILOT_PX4
        ack = command_ack(c, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
        lp = latest(c, "LOCAL_POSITION_NED")
        assert all(math.isfinite(getattr(lp, f)) for f in ("x", "y", "z", "vx", "vy", "vz"))


def test_fuzz_ardupilot_over_tcp_keeps_heartbeat_and_answers_afterwards():
    with VehicleThread("ardupilot", speed_up=2.0) as vt:
        c = vt.client
        assert wait_heartbeat(c) is not None
        assert command_ack(c, mav.MAV_CMD_DO_SET_MODE, 1, 20).result == mav.MAV_RESULT_ACCEPTED  # GUIDED_NOGPS
        sock = c.port
        _run_fuzz(vt, lambda b: sock.sendall(b))
        # a TCP stream may be left mid-frame by the junk: a frame boundary is found again
        sock.sendall(bytes(300))
        _settle(c)
        drain(c)
        assert wait_heartbeat(c, 3.0) is not None
        ack = None
        for _ in range(3):
            ack = command_ack(c, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout_s=1.0)
            if ack is not None:
                break
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
