"""The barrier with the autopilot's lag in the loop, as a picture: `python
benchmarks/plot_compensation.py [--out docs/compensation-bound.png]`

In-process, through PX4 SIH's identified inner loop (100 ms delay, 150 ms lag), no estimate error,
the paper-style disturbance tripled: the figure-eight pushed to 111 mm from the x upper bound
(2.5 m; 1.05 times the compensated loop's computed margin, offboard/control/barrier_margin.py),
flown by the plain law with the gentle gains our runner flew the real PX4 with (preset
figure-eight-predicted: the config refuses it there, its margin is 434 mm; flown anyway) and by
the compensated loop with its higher gains (preset figure-eight-compensated). The plain law
crosses the bound on its first approach (the run ends there); the compensated one never does
(tests/test_compensation.py flies the same case).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from offboard import config  # noqa: E402
from offboard.control.outer_loop import Method  # noqa: E402
from sim.closed_loop import run  # noqa: E402

MARGIN_M = 0.111  # 1.05 times the compensated preset's computed margin (barrier_margin.py: 106 mm)
PUSH = {
    "vehicle": {
        "estimate_error_horizontal_m": 0.0,
        "estimate_error_vertical_m": 0.0,
        "estimate_velocity_error": "true",
    },
    "trajectory": {"center_m": [2.5 - 1.5 - MARGIN_M, 0.0, 2.0]},
    "plant": {"force_disturbance_bias_n": [0.45, -0.3, 0.0], "force_disturbance_amplitude_n": [0.15, 0.15, 0.0]},
    "scenario": {"duration_s": 30.0},
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "compensation-bound.png"))
    args = ap.parse_args()
    path = ROOT / "configs" / "px4-sih.toml"
    fig, ax = plt.subplots(figsize=(9, 4.5))
    # the config refuses the plain law this near the bound (the barrier margin with PX4's loop in
    # it, offboard/control/barrier_margin.py): it is flown here anyway, to show why
    pushed = config.load(path, "figure-eight-compensated", PUSH)
    gentle = config.load(path, "figure-eight-predicted").backstepping
    plain = dataclasses.replace(pushed, compensation=None, backstepping=gentle)
    runs = (
        ("plain law, the recorded flights' gains", plain, "C3"),
        ("compensated, its higher gains", config.load(path, "figure-eight-compensated", PUSH), "C0"),
    )
    for label, cfg, style in runs:
        r = run(cfg, Method.ADAPTIVE)
        rec = r.record
        end = f" (crossed at {r.diverged_at_s:.2f} s)" if r.diverged else f" (max {rec.column('x').max():.3f} m)"
        ax.plot(rec.column("t"), rec.column("x"), style, label=label + end)
        x_d = rec.column("x_d")
        print(f"{label}: {end.strip()}")
    ax.plot(rec.column("t"), x_d, "k:", lw=1, label="reference x_d")
    ax.axhline(2.5, color="k", lw=1.5, label="bound x = 2.5 m")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x [m] (ENU)")
    ax.set_ylim(1.5, 2.6)
    ax.set_title("PX4 SIH's identified loop in the loop: figure-eight 111 mm from the bound, disturbance x3")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
