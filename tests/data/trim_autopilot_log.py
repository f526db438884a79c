"""Trim an autopilot's own log to what `offboard.records.autopilot_log` reads, over a window of the
vehicle's clock.

    python tests/data/trim_autopilot_log.py SOURCE.ulg|SOURCE.bin DEST FROM_S TO_S [TOPIC,...]

ULog (pyulog): the topics of `ULOG_TOPICS` (or those named; first instance; of the bulky ones only
the fields read, `FIELDS`), their samples with FROM_S <= timestamp
<= TO_S plus the last sample before FROM_S (so that a slow topic's state at FROM_S is kept), the
header, formats and parameters as they were; written with pyulog's `write_ulog`.

DataFlash: every FMT / FMTU / UNIT / MULT message, ORGN whenever it came, and the messages of
`DATAFLASH_TYPES` with FROM_S <= TimeUS <= TO_S; each message byte for byte (a DataFlash file is a
plain sequence of messages: 0xA3 0x95, the type, the fields of its FMT's length).
"""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np

from offboard.records.autopilot_log import DATAFLASH_TYPES, ULOG_TOPICS

HEAD = b"\xa3\x95"
FMT_TYPE = 128
ALWAYS = {"FMT", "FMTU", "UNIT", "MULT", "ORGN"}
# the fields offboard.records.autopilot_log reads of the bulky topics (the others are kept whole)
FIELDS = {
    "vehicle_attitude": ("q",),
    "vehicle_attitude_setpoint": ("q_d", "thrust_body"),
    "vehicle_local_position": (
        "x",
        "y",
        "z",
        "vx",
        "vy",
        "vz",
        "ref_lat",
        "ref_lon",
        "ref_alt",
        "xy_global",
        "z_global",
    ),
    "vehicle_status": ("nav_state",),
}


def trim_ulog(src: Path, dst: Path, t0_s: float, t1_s: float, topics: list[str] | None = None) -> None:
    from pyulog import ULog

    ulog = ULog(str(src), topics or list(ULOG_TOPICS))
    kept = []
    for d in ulog.data_list:
        if d.multi_id != 0:
            continue
        t = d.data["timestamp"] * 1e-6
        sel = (t >= t0_s) & (t <= t1_s)
        before = np.nonzero(t < t0_s)[0]
        if before.size:
            sel[before[-1]] = True
        d.data = {k: v[sel] for k, v in d.data.items()}
        if d.name in FIELDS:  # only the fields read: the format is rewritten to match
            wanted = {"timestamp", *FIELDS[d.name]}
            d.field_data = [f for f in d.field_data if f.field_name.split("[")[0] in wanted]
            fmt = ulog.message_formats[d.name]
            fmt.fields = [f for f in fmt.fields if f[2] in wanted]
        kept.append(d)
    ulog._data_list = kept
    ulog._logged_messages = []
    ulog.write_ulog(str(dst))


def trim_dataflash(src: Path, dst: Path, t0_s: float, t1_s: float) -> None:
    raw = src.read_bytes()
    fmts: dict[int, tuple[str, int, bool]] = {FMT_TYPE: ("FMT", 89, False)}  # name, length, TimeUS first
    out, i = bytearray(), 0
    while i + 3 <= len(raw):
        if raw[i : i + 2] != HEAD or raw[i + 2] not in fmts:
            i += 1  # resynchronise, as DFReader does
            continue
        name, length, timed = fmts[raw[i + 2]]
        msg = raw[i : i + length]
        if len(msg) < length:
            break
        if name == "FMT":
            typ, ln = msg[3], msg[4]
            fname = msg[5:9].rstrip(b"\0").decode()
            form = msg[9:25].rstrip(b"\0").decode()
            cols = msg[25:89].rstrip(b"\0").decode()
            fmts[typ] = (fname, ln, form.startswith("Q") and cols.startswith("TimeUS"))
        keep = name in ALWAYS
        if not keep and name in DATAFLASH_TYPES and timed:
            t = struct.unpack_from("<Q", msg, 3)[0] * 1e-6
            keep = t0_s <= t <= t1_s
        if keep:
            out += msg
        i += length
    dst.write_bytes(bytes(out))


def main(argv: list[str]) -> int:
    if len(argv) not in (4, 5):
        print(__doc__, file=sys.stderr)
        return 2
    src, dst, t0, t1 = Path(argv[0]), Path(argv[1]), float(argv[2]), float(argv[3])
    if src.suffix.lower() == ".ulg":
        trim_ulog(src, dst, t0, t1, argv[4].split(",") if len(argv) == 5 else None)
    else:
        trim_dataflash(src, dst, t0, t1)
    print(f"{dst}: {dst.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
