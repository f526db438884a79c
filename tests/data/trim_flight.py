"""How the recorded flights under tests/data were trimmed: only what `offboard analyze` reads.

    python tests/data/trim_flight.py SOURCE_DIR tests/data/<autopilot>/<flight>

From SOURCE_DIR's flight.csv: the columns the analysis needs (`offboard.records.analysis.NEEDED`, plus
`phase`), the rows of the scenario from t >= FROM_S (all rows when there are none: a flight that
never started). From its second-link.tlog: HOME_POSITION, LOCAL_POSITION_NED and the truth
(HIL_STATE_QUATERNION / SIM_STATE) from MARGIN_S before the first kept row's vehicle time to
MARGIN_S after the last, plus the last HOME_POSITION before that span; each frame byte for byte
with its arrival time, as pymavlink's tlog format stores it (8-byte big-endian microseconds, then
the frame).
"""

from __future__ import annotations

import csv
import struct
import sys
from pathlib import Path

from pymavlink import mavutil

from offboard.records.analysis import NEEDED, SCENARIO_PHASE, TRUTH_TYPES

FROM_S = 8.0  # a little before the metrics' 10 s
MARGIN_S = 3.0  # of vehicle time either side (the clock offset's running median needs ~1 s)
KEEP = ("HOME_POSITION", "LOCAL_POSITION_NED", *TRUTH_TYPES)


def trim_csv(src: Path, dst: Path) -> tuple[float, float]:
    with src.open(newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    columns = [c for c in (*NEEDED, "phase") if c in (reader.fieldnames or ())]
    scenario = [r for r in rows if "phase" not in r or int(float(r["phase"])) == SCENARIO_PHASE]
    kept = [r for r in scenario if float(r["t"]) >= FROM_S]
    kept = kept or rows
    with dst.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        writer.writerows([r[c] for c in columns] for r in kept)
    t_vehicle = [float(r["t_vehicle"]) for r in kept]
    return min(t_vehicle) - MARGIN_S, max(t_vehicle) + MARGIN_S


def trim_tlog(src: Path, dst: Path, t_from: float, t_to: float) -> None:
    log = mavutil.mavlink_connection(str(src))
    frames, last_home, offset = [], None, None
    while (msg := log.recv_match(type=list(KEEP))) is not None:
        if msg.get_type() == "LOCAL_POSITION_NED":
            offset = msg._timestamp - msg.time_boot_ms * 1e-3  # the clock at this point of the file
        if offset is None:
            continue
        frame = struct.pack(">Q", round(msg._timestamp * 1e6)) + bytes(msg.get_msgbuf())
        t_vehicle = msg._timestamp - offset
        if t_vehicle < t_from and msg.get_type() == "HOME_POSITION":
            last_home = frame
        elif t_from <= t_vehicle <= t_to:
            frames.append(frame)
    dst.write_bytes((last_home or b"") + b"".join(frames))


def main(src_dir: str, dst_dir: str) -> None:
    src, dst = Path(src_dir), Path(dst_dir)
    dst.mkdir(parents=True, exist_ok=True)
    t_from, t_to = trim_csv(src / "flight.csv", dst / "flight.csv")
    trim_tlog(src / "second-link.tlog", dst / "second-link.tlog", t_from, t_to)


if __name__ == "__main__":
    main(*sys.argv[1:3])
