"""How the report's fixtures under tests/data/loopback-sim and tests/data/campaign were made.

    offboard sim --log-dir /tmp/sim                 # configs/paper.toml, best, PX4, lockstep
    offboard campaign configs/paper.toml -n 40 --workers 1 --engine reference \\
        --vary plant.mass_kg=uniform:1.5:2.6 --worst 3 --method adaptive,pd --out /tmp/camp
    python tests/data/trim_report_fixtures.py flight /tmp/sim tests/data/loopback-sim/best-lockstep
    python tests/data/trim_report_fixtures.py campaign /tmp/camp tests/data/campaign/mass-adaptive-pd

A flight: every EVERY-th row of flight.csv (all its columns, as written) and its summary.json with
the config's path made relative to the repository (the report loads it for the bounds). A
campaign: its summary.json (the worst flights' paths reduced to their names) and its flights table
as flights.csv (the CSV the campaign writes without pyarrow).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

EVERY = 10  # 100 Hz rows -> 10 Hz


def _relative_config(doc: dict) -> None:
    config = doc.get("config")
    if config and "configs/" in config:
        doc["config"] = "configs/" + config.split("configs/", 1)[1]


def trim_flight(src: Path, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    lines = (src / "flight.csv").read_text().splitlines(keepends=True)
    (dst / "flight.csv").write_text(lines[0] + "".join(lines[1::EVERY]))
    doc = json.loads((src / "summary.json").read_text())
    _relative_config(doc)
    doc["files"] = {k: Path(v).name if isinstance(v, str) else v for k, v in doc.get("files", {}).items()}
    doc["files"]["plots"] = []
    for run in doc.get("runs", {}).values():
        run["record"] = Path(run["record"]).name if run.get("record") else run.get("record")
    (dst / "summary.json").write_text(json.dumps(doc, indent=2))


def trim_campaign(src: Path, dst: Path) -> None:
    import pyarrow.parquet as pq

    dst.mkdir(parents=True, exist_ok=True)
    doc = json.loads((src / "summary.json").read_text())
    _relative_config(doc)
    for g in doc["groups"]:
        for w in g["worst"]:
            for key in ("record", "plot"):
                w[key] = Path(w[key]).name if w.get(key) else w.get(key)
            w["command"] = w["command"].replace(f"{src}/", "")
    (dst / "summary.json").write_text(json.dumps(doc, indent=2))
    cols = pq.read_table(src / "flights.parquet").to_pydict()
    with open(dst / "flights.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in zip(*cols.values()):
            w.writerow([repr(v) if isinstance(v, float) else v for v in row])


if __name__ == "__main__":
    kind, src, dst = sys.argv[1:4]
    (trim_flight if kind == "flight" else trim_campaign)(Path(src), Path(dst))
