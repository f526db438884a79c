"""A path from a file, as a picture: `python benchmarks/plot_path.py [--preset path] [--out
docs/path-file.png]`

configs/paper.toml's preset `path` (configs/paths/slalom.csv, untimed, timed by [path]'s limits,
best's gains) flown in-process by Method 1 with the paper's disturbances tripled (the case of
tests/test_path.py): the waypoints, the least-snap reference through them and the flown path in
x-y and in z over time, the reference's speed and acceleration against their limits, and the
tracking error. Prints the figures the README quotes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from offboard.config import loading as config  # noqa: E402
from offboard.control.outer_loop import Method  # noqa: E402
from offboard.records.metrics import table2  # noqa: E402
from offboard.reference import path as path_mod  # noqa: E402
from offboard.reference.path_file import read_waypoints  # noqa: E402
from sim.closed_loop import run  # noqa: E402

DISTURBANCES = (
    "force_disturbance_bias_n",
    "force_disturbance_amplitude_n",
    "torque_disturbance_bias_n_m",
    "torque_disturbance_amplitude_n_m",
)


def _flown(preset: str):
    base = config.load(ROOT / "configs" / "paper.toml", preset)
    tripled = {k: [3 * x for x in base.tables["plant"][k]] for k in DISTURBANCES}
    cfg = config.load(ROOT / "configs" / "paper.toml", preset, {"plant": tripled})
    return cfg, run(cfg, Method.ADAPTIVE)


def _plot(cfg, res, out: str) -> dict:
    ref: path_mod.PathReference = cfg.reference  # type: ignore[assignment]
    w = read_waypoints(cfg.tables["path"]["file"])
    rec = res.record
    t = rec.column("t")
    flown = np.stack([rec.column(c) for c in "xyz"], 1)
    t_ref = np.linspace(0.0, cfg.duration_s, 5001)
    p_ref = ref.positions(t_ref)
    vel = np.array([np.linalg.norm(ref.sample(float(x)).vel_enu_m_s) for x in t_ref])
    acc = np.array([np.linalg.norm(ref.sample(float(x)).acc_enu_m_s2) for x in t_ref])
    err_mm = 1e3 * np.linalg.norm(flown - np.stack([rec.column(c + "_d") for c in "xyz"], 1), axis=1)
    lim = cfg.tables["path"]
    lo, hi = cfg.bounds.lower_m, cfg.bounds.upper_m

    fig, ax = plt.subplots(2, 2, figsize=(12, 8.5))
    a = ax[0, 0]
    a.add_patch(plt.Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, color="r", lw=1.2))
    a.plot(p_ref[:, 0], p_ref[:, 1], "C0", lw=2.5, alpha=0.5, label="reference (least snap)")
    a.plot(flown[:, 0], flown[:, 1], "k--", lw=0.9, label="flown (Method 1, disturbances x3)")
    a.plot(w.pos_enu_m[:, 0], w.pos_enu_m[:, 1], "o", color="C1", ms=7, label="waypoints")
    at: dict[tuple[float, float], list[str]] = {}
    for i, (x, y) in enumerate(w.pos_enu_m[:, :2]):
        at.setdefault((float(x), float(y)), []).append(w.labels[i])
    for (x, y), labels in at.items():
        a.annotate(", ".join(labels), (x, y), textcoords="offset points", xytext=(6, 6), fontsize=8)
    a.set(xlabel="x east [m]", ylabel="y north [m]", title="x-y (red: the bounds)", aspect="equal")
    a.legend(loc="lower center", fontsize=8)
    a = ax[0, 1]
    a.plot(t_ref, p_ref[:, 2], "C0", lw=2.5, alpha=0.5, label="reference z")
    a.plot(t, flown[:, 2], "k--", lw=0.9, label="flown z")
    a.plot(ref.knots_s, w.pos_enu_m[:, 2], "o", color="C1", label="waypoints (at their allocated times)")
    a.set(xlabel="t [s]", ylabel="z up [m]", title="z over time")
    a.legend(fontsize=8)
    a = ax[1, 0]
    a.plot(t_ref, vel, "C0", label="|v| reference [m/s]")
    a.plot(t_ref, acc, "C2", label="|a| reference [m/s^2]")
    a.axhline(lim["max_speed_m_s"], color="C0", ls=":", label="path.max_speed_m_s")
    a.axhline(lim["max_acceleration_m_s2"], color="C2", ls=":", label="path.max_acceleration_m_s2")
    a.set(xlabel="t [s]", title="the reference's speed and acceleration, and their limits")
    a.legend(fontsize=8)
    a = ax[1, 1]
    a.semilogy(t, np.maximum(err_mm, 1e-4), "k", lw=0.8)
    a.set(xlabel="t [s]", ylabel="|p - p_d| [mm]", title="tracking error (in-process, disturbances x3)")
    fig.suptitle(f"{Path(w.source).name} through [presets.{cfg.preset}] of configs/paper.toml")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    m = table2(rec, cfg.bounds, diverged=res.diverged)
    p = path_mod.peaks(ref)
    return {
        "path_s": ref.end_s,
        "peak_speed_m_s": p.speed_m_s[0],
        "peak_acceleration_m_s2": p.acceleration_m_s2[0],
        "extent_m": ref.position_extent(0.0, cfg.duration_s),
        "rms_mm_t_ge_10": 1e3 * m["rms_position_error_m"],
        "max_error_mm": float(err_mm.max()),
        "max_error_at_s": float(t[int(np.argmax(err_mm))]),
        "bound_violation": m["bound_violation"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="path")
    ap.add_argument("--out", default=str(ROOT / "docs" / "path-file.png"))
    args = ap.parse_args()
    cfg, res = _flown(args.preset)
    figures = _plot(cfg, res, args.out)
    for k, v in figures.items():
        print(f"{k}: {v}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
