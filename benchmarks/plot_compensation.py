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

from offboard.config import loading as config  # noqa: E402
from offboard.control.barrier_margin import AxisLoop, least_margin_with_disturbance_m  # noqa: E402
from offboard.control.outer_loop import Method  # noqa: E402
from sim.closed_loop import run  # noqa: E402

DISTURBANCE = {"force_disturbance_bias_n": [0.45, -0.3, 0.0], "force_disturbance_amplitude_n": [0.15, 0.15, 0.0]}
CALM = {"estimate_error_horizontal_m": 0.0, "estimate_error_vertical_m": 0.0, "estimate_velocity_error": "true"}


def pushed_overrides(path: Path) -> tuple[dict, float]:
    """The compensated figure-eight 1.05 times its computed margin from the x upper bound (2.5 m),
    the disturbance tripled and the margin's disturbance bound set to its peak over the true mass;
    the tilt limit at 45 deg so that the law's answer to that bound fits, as the guarantee needs
    (tests/test_compensation.py flies the same case)."""
    base = config.load(path, "figure-eight-compensated", {"vehicle": CALM})
    bs, mass = base.backstepping, base.plant.mass_kg
    bound = [(abs(b) + abs(a)) / mass for b, a in zip(*DISTURBANCE.values())]
    margin = 1.05 * least_margin_with_disturbance_m(
        base.bounds.axes()[0], AxisLoop(bs.k1[0], bs.k2[0], 0.01, bs.cross_weight), True, bound[0]
    )
    over = {
        "vehicle": CALM,
        "trajectory": {"center_m": [2.5 - 1.5 - margin, 0.0, 2.0]},
        "plant": DISTURBANCE,
        "limits": {"disturbance_bound_m_s2": bound, "max_tilt_deg": 45.0},
        "scenario": {"duration_s": 30.0},
    }
    return over, margin


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "compensation-bound.png"))
    args = ap.parse_args()
    path = ROOT / "configs" / "px4-sih.toml"
    fig, ax = plt.subplots(figsize=(9, 4.5))
    # the config refuses the plain law this near the bound (the barrier margin with PX4's loop in
    # it, offboard/control/barrier_margin.py): it is flown here anyway, to show why
    push, margin = pushed_overrides(path)
    pushed = config.load(path, "figure-eight-compensated", push)
    gentle = config.load(path, "figure-eight-predicted").backstepping
    plain = dataclasses.replace(pushed, compensation=None, backstepping=gentle)
    runs = (
        ("plain law, the recorded flights' gains", plain, "C3"),
        ("compensated, its higher gains", pushed, "C0"),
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
    where = f"figure-eight {margin * 1e3:.0f} mm from the bound"
    ax.set_title(f"PX4 SIH's identified loop in the loop: {where}, disturbance x3")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
