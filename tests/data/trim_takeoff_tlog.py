"""How tests/data/ardupilot-sitl/baseline-no-takeoff/flight.tlog was trimmed from the recorded
offboard link of `offboard fly --baseline position` on a real ArduCopter SITL (4.7.0-dev) that
stayed on the ground:

    python tests/data/trim_takeoff_tlog.py SOURCE/flight.tlog tests/data/ardupilot-sitl/baseline-no-takeoff/flight.tlog

From BEFORE_S before our first SET_POSITION_TARGET_LOCAL_NED to the end: both directions'
HEARTBEAT, COMMAND_LONG / COMMAND_ACK, STATUSTEXT, EXTENDED_SYS_STATE, HOME_POSITION, every
LOCAL_POSITION_NED and SET_POSITION_TARGET_LOCAL_NED, and SIM_STATE (the simulator's truth) at
TRUTH_EVERY_S; each frame byte for byte with its arrival time (pymavlink's tlog format: 8-byte
big-endian microseconds, then the frame). The source's console.txt and summary.json are copied
beside it as they were.
"""

from __future__ import annotations

import struct
import sys

from offboard.link.mav import mavutil

BEFORE_S = 1.0
TRUTH_EVERY_S = 0.1
KEPT = (
    "HEARTBEAT",
    "COMMAND_LONG",
    "COMMAND_ACK",
    "STATUSTEXT",
    "EXTENDED_SYS_STATE",
    "HOME_POSITION",
    "LOCAL_POSITION_NED",
    "SET_POSITION_TARGET_LOCAL_NED",
    "SIM_STATE",
)


def first_target_s(src: str) -> float:
    log = mavutil().mavlink_connection(src)
    msg = log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")
    if msg is None:
        raise SystemExit(f"{src}: no SET_POSITION_TARGET_LOCAL_NED")
    return msg._timestamp


def trim(src: str, dst: str) -> int:
    t_from = first_target_s(src) - BEFORE_S
    log = mavutil().mavlink_connection(src)
    n, next_truth_s = 0, t_from
    with open(dst, "wb") as out:
        while (msg := log.recv_match(type=list(KEPT))) is not None:
            t = msg._timestamp
            if t < t_from:
                continue
            if msg.get_type() == "SIM_STATE":
                if t < next_truth_s:
                    continue
                next_truth_s = t + TRUTH_EVERY_S
            out.write(struct.pack(">Q", int(round(t * 1e6))) + msg.get_msgbuf())
            n += 1
    return n


if __name__ == "__main__":
    print(trim(sys.argv[1], sys.argv[2]), "frames")
