"""What a campaign leaves behind: the per-flight table (Parquet when pyarrow is installed, else
CSV), a JSON summary (counts, tails, Table 2 with confidence intervals, the worst flights and
the commands that re-fly them, the timing), the worst flights' records, and the printed report."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from offboard.command.output_paths import Outputs, atomic_path
from offboard.records.record import COLUMNS as RECORD_COLUMNS
from offboard.records.record import Record
from sim.campaign.distributions import Scale
from sim.campaign.metrics import AXES, COLUMNS, WALLS
from sim.campaign.replay import compare_command
from sim.campaign.run import CampaignResult, Group
from sim.campaign.stats import mean_ci, rate_ci, tails
from sim.campaign.tasks import DIVERGED, FAILSAFE, VIOLATED, worst_first

# (label, column, factor, toward_smaller, absolute) of the tails table
TAIL_ROWS = (
    *((f"|sse {a}| mm", f"sse_{a}_m", 1e3, False, True) for a in AXES),
    ("sse norm mm", "sse_norm_m", 1e3, False, False),
    ("RMS mm", "rms_m", 1e3, False, False),
    ("settling s", "settling_time_s", 1.0, False, False),
    *((f"max |{a}| m", f"max_abs_{a}_m", 1.0, False, False) for a in AXES),
    *((f"to wall {w} m", f"wall_distance_{w}_m", 1.0, True, False) for w in WALLS),
    ("max tilt deg", "max_tilt_deg", 1.0, False, False),
)
CATEGORY = {DIVERGED: "diverged", VIOLATED: "bound violation", FAILSAFE: "failsafe"}


def vary_columns(result: CampaignResult) -> list[str]:
    return [v.text + (":scale" if isinstance(v.dist, Scale) else "") for v in result.spec.varies]


def sweep_labels(result: CampaignResult) -> list[str]:
    """Each --sweep key, marked `:scale` when its values are factors of the config's."""
    return [s.text + (":scale" if isinstance(s.dist, Scale) else "") for s in result.sweeps]


def sweep_columns(result: CampaignResult) -> list[str]:
    return ["sweep:" + label for label in sweep_labels(result)]


def table_columns(result: CampaignResult) -> dict[str, list]:
    """One row per (gain set, method, flight): the campaign's seed and the flight's index (together
    they name its draws), its link's seed, swept and drawn values, metrics, why it ended early."""
    cols: dict[str, list] = {"gain_set": [], "method": [], "seed": [], "flight": [], "link_seed": []}
    for name in (*sweep_columns(result), *vary_columns(result), *COLUMNS, "reason"):
        cols[name] = []
    for g in result.groups:
        for j, f in enumerate(g.flights):
            cols["gain_set"].append(g.gain_set.index)
            cols["method"].append(g.method.value)
            cols["seed"].append(result.spec.seed)  # flight i draws from SeedSequence(seed, (0, i))
            cols["flight"].append(f.index)
            cols["link_seed"].append(f.link_seed)
            for name, v in zip(sweep_columns(result), g.gain_set.values):
                cols[name].append(v)
            for name, v in zip(vary_columns(result), f.drawn):
                cols[name].append(v)
            for name in COLUMNS:
                cols[name].append(g.metrics[name][j].item())
            cols["reason"].append(g.reasons[j])
    return cols


def write_table(result: CampaignResult, out_dir: Path, fmt: str = "auto") -> Path:
    """flights.parquet (fmt parquet, or auto with pyarrow installed) or flights.csv."""
    cols = table_columns(result)
    if fmt in ("auto", "parquet"):
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            if fmt == "parquet":
                raise
        else:
            path = out_dir / "flights.parquet"
            with atomic_path(path) as tmp:
                pq.write_table(pa.table(cols), tmp)
            return path
    path = out_dir / "flights.csv"
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in zip(*cols.values()):
            w.writerow([repr(v) if isinstance(v, float) else v for v in row])
    return path


def read_table(path: str | Path) -> dict[str, list]:
    """The table written by write_table, as {column: values} (for tests and notebooks)."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return pq.read_table(path).to_pydict()
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return {h: [r[i] for r in rows[1:]] for i, h in enumerate(rows[0])}


def _jsonable(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    return x


def group_summary(g: Group) -> dict:
    m = g.metrics
    n = len(g.flights)
    tails_ = {}
    for label, col, k, smaller, absolute in TAIL_ROWS:
        x = np.abs(m[col]) if absolute else m[col]
        tails_[col] = {**tails(x * k, smaller), "label": label}
    flown = ~m["diverged"]
    table2 = {
        "bound_violation": rate_ci(int(np.count_nonzero(m["bound_violation"])), n),
        **{f"abs_sse_{a}_m": mean_ci(np.abs(m[f"sse_{a}_m"][flown])) for a in AXES},
        "settling_time_s": mean_ci(m["settling_time_s"][flown]),
        "rms_m": mean_ci(m["rms_m"][flown]),
    }
    return {
        "gain_set": g.gain_set.index,
        "method": g.method.value,
        "flights": n,
        "counts": {
            "bound_violations": int(np.count_nonzero(m["bound_violation"])),
            "divergences": int(np.count_nonzero(m["diverged"])),
            "failsafes": int(np.count_nonzero(m["failsafe"])),
        },
        "tails": tails_,
        "table2": table2,
    }


def category_of(m: dict, j: int) -> str:
    for name, key in (("diverged", "diverged"), ("bound violation", "bound_violation"), ("failsafe", "failsafe")):
        if m[key][j]:
            return name
    return "flown"


def worst_stem(g: Group, flight: int) -> str:
    """The name (no suffix) of a worst flight's files under worst/: its record and its figure."""
    return f"set{g.gain_set.index}-{g.method.value}-flight{flight}"


def _write_csv(rec: Record, path: Path) -> Path:
    with atomic_path(path) as tmp:
        rec.write_csv(tmp)
    return path


def write_worst(
    result: CampaignResult, g: Group, out_dir: Path, options: frozenset[str], k: int, outputs: Outputs | None = None
) -> list[dict]:
    """The group's k worst flights: record CSV, and the command that re-flies each. With `outputs`
    a record that cannot be written (a full disk) is kept there and its `record` is None."""
    outputs = outputs or Outputs()
    order = worst_first(g.metrics, np.arange(len(g.flights)))[:k]
    spec, rows = result.spec, []
    # the engine that flew every chunk when there was one ("kernel", "reference"), else what was asked
    engine = result.engine if result.engine in ("reference", "kernel") else spec.engine
    for j in order:
        f = g.flights[int(j)]
        stem = worst_stem(g, f.index)
        rec = Record(RECORD_COLUMNS)
        for row in g.worst[f.index]:
            rec.append(tuple(float(v) for v in row))
        path = out_dir / "worst" / f"{stem}.csv"
        written = outputs.attempt("--out", path, _write_csv, rec, path)
        cmd = compare_command(
            f, spec.config_path, result.base.preset, g.method, engine, options, str(out_dir / "refly" / stem)
        )
        rows.append(
            {
                "flight": f.index,
                "link_seed": f.link_seed,
                "category": category_of(g.metrics, int(j)),
                "reason": g.reasons[int(j)],
                "rms_m": g.metrics["rms_m"][j].item(),
                "bound_violation_m": g.metrics["bound_violation_m"][j].item(),
                "record": str(written) if written else None,
                "command": cmd,
                "overrides": f.overrides,  # what its config got on top of the preset (the report's bounds)
            }
        )
    return rows
