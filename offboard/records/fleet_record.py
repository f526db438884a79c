"""The fleet's combined record and figure: `fleet.csv` (every vehicle's scenario rows with a
`vehicle` column, fleet frame), `separation.csv` (each vehicle's smallest distance to a peer,
every cycle, as its law saw it), the figure `fleet.png` (x-y tracks against their references, and
the separation over time against d_min) and the summary's `fleet` part.

The separation here is what the laws saw: the peers' latest estimates extrapolated over their
age, each cycle, with the fleet's wall clock (seconds since it started, the one clock common to
every pacing) and the vehicle's scenario time (what the figure draws it against). Each
vehicle's own records (flight.csv, summary.json, plots) are in vehicle-<i>/.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from offboard.command.output_paths import atomic_path, save_figure
from offboard.control.barrier import PositionBounds
from offboard.records.record import Record

FLEET_CSV, SEPARATION_CSV, FLEET_PNG = "fleet.csv", "separation.csv", "fleet.png"


def write_fleet_csv(records: list[Record], path: Path) -> Path:
    """The vehicles' records in one file, the `vehicle` column first."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        columns = records[0].columns if records else ()
        w.writerow(("vehicle", *columns))
        for i, rec in enumerate(records):
            for row in rec.rows:
                w.writerow((i, *(f"{x:.6g}" if isinstance(x, float) else x for x in row)))
    return path


Sample = tuple[float, int, float, float]  # fleet seconds, vehicle, distance to the nearest peer, scenario s


def write_separation_csv(samples: list[Sample], path: Path) -> Path:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("t_s", "vehicle", "min_distance_m", "t_scenario_s"))
        for t, i, d, ts in samples:
            w.writerow((f"{t:.4f}", i, f"{d:.5f}" if math.isfinite(d) else "nan", f"{ts:.4f}"))
    return path


def separation_summary(samples: list[Sample], d_min_m: float) -> dict:
    finite = [d for _t, _i, d, _ts in samples if math.isfinite(d)]
    closest = min(finite) if finite else None
    return {
        "min_separation_m": closest,
        "d_min_m": d_min_m,
        "separation_violations": sum(1 for d in finite if d <= d_min_m),
        "samples": len(samples),
    }


def aligned_min_distance(records: list[Record], prefix: str = "") -> float | None:
    """The smallest distance between two vehicles at equal scenario times (rows matched to the
    10 ms), from columns x, y, z (or x_true, ... with prefix "_true" as the suffix): in lockstep
    equal scenario times are the same instant; in real time they are as far apart as the
    vehicles' scenario starts (printed by `offboard fleet`). None without two vehicles' rows."""
    cols = [f"{c}{prefix}" for c in ("x", "y", "z")]
    at: dict[int, dict[int, tuple[float, float, float]]] = {}  # 10 ms slot -> vehicle -> position
    for v, rec in enumerate(records):
        if len(rec) == 0 or not all(rec.has(c) for c in cols):
            continue
        for t, x, y, z in zip(rec.column("t"), *(rec.column(c) for c in cols)):
            if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
                at.setdefault(round(float(t) * 100), {})[v] = (float(x), float(y), float(z))
    best = math.inf
    for by_vehicle in at.values():
        ps = list(by_vehicle.values())  # one position per vehicle: never a vehicle against itself
        for i in range(len(ps)):
            for j in range(i + 1, len(ps)):
                best = min(best, math.dist(ps[i], ps[j]))
    return best if math.isfinite(best) else None


def fleet_figure(
    records: list[Record],
    bounds: list[PositionBounds],
    samples: list[Sample],
    d_min_m: float,
    path: Path,
    title: str = "",
) -> Path:
    """x-y tracks of every vehicle (solid) over its reference (dashed) and its bounds (dotted),
    and each vehicle's smallest distance to a peer over time against d_min (matplotlib, Agg:
    imported here, so that the records need no plotting library)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5.6), gridspec_kw={"width_ratios": [1, 1.25]})
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (rec, b) in enumerate(zip(records, bounds)):
        c = colors[i % len(colors)]
        if len(rec) == 0:
            continue
        ax.plot(rec.column("x_d"), rec.column("y_d"), "--", color=c, lw=0.8, alpha=0.6)
        ax.plot(rec.column("x"), rec.column("y"), "-", color=c, lw=1.6, label=f"vehicle {i}")
        ax.plot(rec.column("x")[0], rec.column("y")[0], "o", color=c, ms=4)
        lo, hi = b.lower_m, b.upper_m
        ax.plot([lo[0], hi[0], hi[0], lo[0], lo[0]], [lo[1], lo[1], hi[1], hi[1], lo[1]], ":", color=c, lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (east) m")
    ax.set_ylabel("y (north) m")
    ax.set_title("tracks (solid), references (dashed), bounds (dotted)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right", fontsize=8)
    by_vehicle: dict[int, tuple[list[float], list[float]]] = {}
    for _t, i, d, t in samples:  # against the scenario's clock (the references' clock)
        if math.isfinite(d) and math.isfinite(t):
            ts, ds = by_vehicle.setdefault(i, ([], []))
            ts.append(t)
            ds.append(d)
    for i, (ts, ds) in sorted(by_vehicle.items()):
        bx.plot(ts, ds, color=colors[i % len(colors)], lw=1.2, label=f"vehicle {i}: nearest peer")
    bx.axhline(d_min_m, color="k", lw=1.2, ls="--", label=f"d_min = {d_min_m:g} m")
    finite = [d for _t, _i, d, _ts in samples if math.isfinite(d)]
    if finite:
        bx.set_title(f"separation (as each law saw it): min {min(finite):.3f} m")
    bx.set_ylim(0.0, None)
    bx.set_xlabel("scenario time, s")
    bx.set_ylabel("distance to the nearest peer, m")
    bx.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
