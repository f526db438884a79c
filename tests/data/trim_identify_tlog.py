"""Write the trimmed tlog the identification tests use: only SET_ATTITUDE_TARGET, the attitude
messages and LOCAL_POSITION_NED, from the first SET_ATTITUDE_TARGET for SPAN_S seconds, frames
copied byte for byte with their arrival times.

    python tests/data/trim_identify_tlog.py FLIGHT.tlog OUT.tlog ATTITUDE_TYPE
"""

from __future__ import annotations

import struct
import sys

from offboard.link.mav import mavutil

SPAN_S = 36.0


def trim(src: str, dst: str, attitude_type: str) -> int:
    kept = ("SET_ATTITUDE_TARGET", "LOCAL_POSITION_NED", attitude_type)
    log = mavutil().mavlink_connection(src)
    t0, n = None, 0
    with open(dst, "wb") as out:
        while (msg := log.recv_match(type=list(kept))) is not None:
            if t0 is None:
                if msg.get_type() != "SET_ATTITUDE_TARGET":
                    continue
                t0 = msg._timestamp
            if msg._timestamp > t0 + SPAN_S:
                break
            out.write(struct.pack(">Q", int(round(msg._timestamp * 1e6))) + msg.get_msgbuf())
            n += 1
    return n


if __name__ == "__main__":
    print(trim(sys.argv[1], sys.argv[2], sys.argv[3]), "frames")
