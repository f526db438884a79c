"""Moving corridors as a picture: `python benchmarks/plot_corridor.py [--out docs/moving-corridor.png]`

In-process, configs/corridor.toml (the paper's disturbances tripled, the `best` gains):

- left, preset `squeeze`: a box narrowing onto the hovering vehicle, per axis, its walls over time
  (shaded) and the position flown by Method 1 and by PD (no barrier);
- right, preset `tube`: the paper's trajectory in a tube narrowing from 2 m (x, y) / 0.75 m (z) to
  0.4 m / 0.15 m half width: the x-y view with the narrowed tube drawn every 0.25 s, z against its walls, and
  both runs' distance to the nearest wall (the margins the README quotes).

tests/test_corridor.py flies the same presets with thresholds.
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
from offboard.records.metrics import walls_of  # noqa: E402
from sim.closed_loop import run  # noqa: E402

CORRIDORS = ROOT / "configs" / "corridor.toml"
TUBE_DRAWN_FROM_S = 20.0  # the tube preset's narrowing ends here


def flown(preset: str, method: Method) -> dict:
    cfg = config.load(CORRIDORS, preset)
    res = run(cfg, method)
    rec = res.record
    t = rec.column("t")
    pos = np.stack([rec.column(c) for c in ("x", "y", "z")], axis=1)
    ref = np.stack([rec.column(c) for c in ("x_d", "y_d", "z_d")], axis=1)
    lower, upper = walls_of(t, cfg.bounds, cfg.corridor)
    near = np.minimum(pos - lower, upper - pos)
    return {"cfg": cfg, "res": res, "t": t, "pos": pos, "ref": ref, "lower": lower, "upper": upper, "near": near}


def summary(name: str, r: dict) -> str:
    near = r["near"].min(axis=0)
    end = r["t"] >= r["t"][-1] - 5.0
    half = 0.5 * (r["upper"][-1] - r["lower"][-1])
    return (
        f"{name}: diverged {r['res'].diverged}; nearest wall (x, y, z) {1e3 * near[0]:.1f}, {1e3 * near[1]:.1f}, "
        f"{1e3 * near[2]:.1f} mm; last 5 s {1e3 * r['near'][end].min():.1f} mm; final half width "
        f"{1e3 * half[0]:.0f}, {1e3 * half[1]:.0f}, {1e3 * half[2]:.0f} mm"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "moving-corridor.png"))
    args = ap.parse_args(argv)
    squeeze = {m: flown("squeeze", m) for m in (Method.ADAPTIVE, Method.PD)}
    tube = flown("tube", Method.ADAPTIVE)
    for m, r in squeeze.items():
        print(summary(f"squeeze {m.value}", r))
    print(summary("tube adaptive", tube))

    fig, axs = plt.subplots(3, 2, figsize=(13, 10))
    a = squeeze[Method.ADAPTIVE]
    for i, name in enumerate("xyz"):
        ax = axs[i, 0]
        ax.fill_between(a["t"], a["lower"][:, i], a["upper"][:, i], color="tab:green", alpha=0.15, label="corridor")
        ax.plot(a["t"], a["lower"][:, i], "g", lw=0.8)
        ax.plot(a["t"], a["upper"][:, i], "g", lw=0.8)
        ax.plot(a["t"], a["ref"][:, i], "k--", lw=0.8, label="reference")
        ax.plot(a["t"], a["pos"][:, i], "tab:blue", lw=1.2, label="Method 1")
        pd = squeeze[Method.PD]
        ax.plot(pd["t"], pd["pos"][:, i], "tab:orange", lw=0.8, label="PD (no barrier)")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
    axs[0, 0].set_title("squeeze: a box narrowing onto the hovering vehicle (disturbances x3)")
    axs[0, 0].legend(loc="lower left", fontsize=8)
    axs[2, 0].set_xlabel("t [s]")

    ax = axs[0, 1]
    for k in range(0, len(tube["t"]), 25):
        if tube["t"][k] < TUBE_DRAWN_FROM_S and k > 0:
            continue
        lo, hi = tube["lower"][k], tube["upper"][k]
        first = k == 0
        ax.add_patch(
            plt.Rectangle(
                (lo[0], lo[1]),
                hi[0] - lo[0],
                hi[1] - lo[1],
                fc="none",
                ec="tab:green",
                lw=1.0 if first else 0.4,
                ls="--" if first else "-",
            )
        )
    ax.plot(tube["ref"][:, 0], tube["ref"][:, 1], "k--", lw=0.8, label="reference")
    ax.plot(tube["pos"][:, 0], tube["pos"][:, 1], "tab:blue", lw=1.0, label="Method 1")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"tube: at t = 0 (dashed) and every 0.25 s from {TUBE_DRAWN_FROM_S:g} s (narrowed)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)

    ax = axs[1, 1]
    ax.fill_between(tube["t"], tube["lower"][:, 2], tube["upper"][:, 2], color="tab:green", alpha=0.15, label="tube")
    ax.plot(tube["t"], tube["ref"][:, 2], "k--", lw=0.8, label="reference")
    ax.plot(tube["t"], tube["pos"][:, 2], "tab:blue", lw=1.0, label="Method 1")
    ax.set_ylabel("z [m]")
    ax.set_title("tube: z against its walls")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)

    ax = axs[2, 1]
    for label, r, style in (
        ("squeeze, Method 1", squeeze[Method.ADAPTIVE], "tab:blue"),
        ("squeeze, PD", squeeze[Method.PD], "tab:orange"),
        ("tube, Method 1", tube, "tab:purple"),
    ):
        ax.plot(r["t"], 1e3 * r["near"].min(axis=1), style, lw=1.0, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance to the nearest wall [mm]")
    ax.set_title("how close the walls came (never crossed: > 0 throughout)")
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
