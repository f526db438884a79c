"""Trim a recorded tlog to the frames a replay test reads, byte for byte with their arrival times.

    python tests/data/trim_tlog.py SOURCE.tlog DEST.tlog TYPE[,TYPE...] [FROM_S TO_S]

Keeps the frames of the given message types (every frame: `*`) whose arrival time lies within
[FROM_S, TO_S] seconds of the first frame's (the whole file without them). pymavlink's tlog
format: 8-byte big-endian microseconds of arrival, then the frame as it came.
"""

from __future__ import annotations

import struct
import sys
from pathlib import Path

from pymavlink import mavutil


def trim(src: Path, dst: Path, types: set[str], from_s: float, to_s: float) -> int:
    m = mavutil.mavlink_connection(str(src))
    kept, t0 = 0, None
    with dst.open("wb") as out:
        while (msg := m.recv_msg()) is not None:
            t = msg._timestamp
            t0 = t if t0 is None else t0
            if msg.get_type() == "BAD_DATA" or not from_s <= t - t0 <= to_s:
                continue
            if "*" in types or msg.get_type() in types:
                out.write(struct.pack(">Q", int(round(t * 1e6))) + msg.get_msgbuf())
                kept += 1
    return kept


if __name__ == "__main__":
    a = sys.argv[1:]
    if len(a) not in (3, 5):
        sys.exit(__doc__)
    span = (float(a[3]), float(a[4])) if len(a) == 5 else (0.0, float("inf"))
    print(trim(Path(a[0]), Path(a[1]), set(a[2].split(",")), *span), "frames kept")
