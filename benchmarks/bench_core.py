"""Speed of the control core and the plant, and of one 50 s flight of the paper's scenario.

    python benchmarks/bench_core.py [--preset best] [--repeat 5]

Prints microseconds per outer-law step, per inner-law step and per plant (RK4) step (best of
`repeat` timings of many calls, so a busy machine inflates the figures rather than hiding cost),
and the wall time of complete 50 s runs at the preset's rates. Target: one 50 s run with the
1 kHz inner loop in <= 1 s (>= 50x real time) on a 2-core machine.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from offboard.config import loading as config
from offboard.control.attitude import AttitudeAdaptiveState, attitude_law
from offboard.control.outer_loop import Method, outer_step
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import AttitudeThrustCommand, RotationalState, TranslationalState
from offboard.conversions.frames import matrix_from_euler_zyx
from sim.airframe import Airframe, AirframeRates
from sim.closed_loop import initial_plant_state, run
from sim.dynamics import pack, rk4_step


def best_us(fn, n: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="best")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    cfg = config.load(preset=args.preset)
    print(
        f"python {platform.python_version()} on {platform.machine()}, preset {cfg.preset}: "
        f"outer {cfg.rates.outer_hz:g} Hz, inner {cfg.rates.inner_hz:g} Hz, plant {cfg.rates.plant_hz:g} Hz"
    )

    params = cfg.outer_params(Method.ADAPTIVE)
    state = TranslationalState((0.3, 1.2, 0.1), (0.5, -0.2, 0.05))
    ref = cfg.reference.sample(1.0)
    adaptive = PositionAdaptiveState((0.01, 0.01, 0.01), (0.1, 0.1, 0.2))
    us_outer = best_us(lambda: outer_step(state, ref, params, adaptive, 0.01), 5000, args.repeat)

    rot = RotationalState(matrix_from_euler_zyx(0.1, -0.05, 0.2), (0.1, 0.2, -0.1))
    cmd = AttitudeThrustCommand(16.0, matrix_from_euler_zyx(0.12, -0.04, 0.21), (0.0, 0.0, 0.01))
    aa = AttitudeAdaptiveState()
    us_inner = best_us(lambda: attitude_law(rot, cmd, cfg.attitude, aa, 0.001), 20000, args.repeat)

    x = pack(initial_plant_state(cfg))
    u = (16.0, 0.001, -0.002, 0.0005)
    us_plant = best_us(lambda: rk4_step(0.5, x, u, 1.0 / cfg.rates.plant_hz, cfg.plant), 20000, args.repeat)

    af = Airframe(
        cfg.plant, cfg.attitude, AirframeRates(cfg.rates.inner_hz, cfg.rates.plant_hz), initial_plant_state(cfg)
    )
    hover = AttitudeThrustCommand(cfg.plant.mass_kg * cfg.plant.gravity_m_s2)
    us_airframe = best_us(lambda: af.inner_step(hover), 20000, args.repeat)

    print(f"outer-law step (Method 1, with limits and adaptation): {us_outer:7.1f} us")
    print(f"inner-law step (attitude law on SO(3)):                {us_inner:7.1f} us")
    print(f"plant step (RK4, 18 states, re-orthonormalised):       {us_plant:7.1f} us")
    print(f"airframe inner period (law + plant substeps + glue):   {us_airframe:7.1f} us")

    walls = []
    for _ in range(args.repeat):
        res = run(cfg, Method.ADAPTIVE)
        walls.append(res.wall_time_s)
    w = min(walls)
    print(
        f"one {cfg.duration_s:g} s run, Method 1: best {w:.3f} s, median {sorted(walls)[len(walls) // 2]:.3f} s "
        f"wall ({cfg.duration_s / w:.0f}x real time; target <= 1 s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
