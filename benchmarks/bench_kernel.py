"""Speed of the compiled closed loop (sim/kernel) against the readable reference.

    python benchmarks/bench_kernel.py [--vehicles 1000] [--duration 50] [--repeat 5]

Prints: the kernel's cold compile (a fresh numba cache in a subprocess) and its load from that
cache; one 50 s paper flight (the best preset, each method) after compilation, best of `repeat`
(target <= 10 ms, >= 5,000x real time); vehicle-plant-steps/s for a batch of randomized vehicles
(mass and inertia +/-30 %, disturbances 0 to 3x the paper's with a random phase, initial
position +/-0.5 m) on all cores (target >= 10 million on 2 cores); and the reference loop's figures
beside them. A busy machine inflates every figure: the load average is printed with them.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import math
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from offboard.config import loading as config  # noqa: E402
from offboard.config.types import Config  # noqa: E402
from offboard.control.outer_loop import Method  # noqa: E402
from sim.batch import fly_batch  # noqa: E402

_PROBE = (
    "import time; t0 = time.perf_counter(); from sim.kernel import warm_up; c = warm_up(stream=None); "
    "print(time.perf_counter() - t0, -1.0 if c is None else c)"
)


def compile_times() -> tuple[float, float]:
    """(cold compile s, import + load from the on-disk cache s), each in a fresh process."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        probe = [sys.executable, "-c", _PROBE]
        runs = [subprocess.run(probe, env=env, cwd=ROOT, check=True, capture_output=True, text=True) for _ in range(2)]
    (_, cold), (load, again) = (tuple(map(float, r.stdout.split())) for r in runs)
    if again >= 0:
        raise RuntimeError("the second process compiled again: numba's on-disk cache did not serve it")
    return cold, load


def randomized(base: Config, n: int, seed: int = 1) -> list[Config]:
    """n vehicles of the paper scenario's envelope (see the module docstring)."""
    rng = random.Random(seed)
    out = []
    p = base.plant
    for _ in range(n):
        k, phase = rng.uniform(0.0, 3.0), rng.uniform(0.0, 2.0 * math.pi)  # one phase: the paper's sin(t) in both
        fd = dc.replace(p.force_disturbance_n.scaled(k), phase_rad=phase)
        td = dc.replace(p.torque_disturbance_n_m.scaled(k), phase_rad=phase)
        plant = dc.replace(
            p,
            mass_kg=p.mass_kg * rng.uniform(0.7, 1.3),
            inertia_kg_m2=tuple(j * rng.uniform(0.7, 1.3) for j in p.inertia_kg_m2),
            force_disturbance_n=fd,
            torque_disturbance_n_m=td,
        )
        x0 = tuple(rng.uniform(-0.5, 0.5) for _ in range(3))
        out.append(dc.replace(base, plant=plant, initial_position_enu_m=x0))
    return out


def plant_steps(cfg: Config, rows: int) -> int:
    r = cfg.rates
    return (rows - 1) * max(1, round(r.inner_hz / r.outer_hz)) * round(r.plant_hz / r.inner_hz)


def best_of(fn, repeat: int) -> tuple[float, float]:
    """(best wall s, best CPU s of this process) of `repeat` calls: on a machine other jobs load,
    the CPU time is what the work costs and the wall time what it took."""
    best, best_cpu = float("inf"), float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return best, best_cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=50.0, help="of each randomized flight, s")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    import numba

    from sim.kernel import warm_up

    print(f"{os.cpu_count()} cores, numba {numba.__version__} on {numba.get_num_threads()} threads, "
          f"Python {sys.version.split()[0]}, load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    cold, load = compile_times()
    print(f"compile: cold {cold:.1f} s; from the on-disk cache {load:.2f} s (in a fresh process)")
    warm_up(stream=None)
    best = config.load(ROOT / "configs/paper.toml", "best")
    for method in Method:
        t, cpu = best_of(lambda m=method: fly_batch([best], m, engine="kernel"), args.repeat)
        print(f"one 50 s paper flight [best] {method.value:>12}: kernel {t * 1e3:6.1f} ms wall, "
              f"{cpu * 1e3:5.1f} ms CPU ({50.0 / t:,.0f}x real time)")  # fmt: skip
    t_ref, cpu_ref = best_of(lambda: fly_batch([best], Method.ADAPTIVE, engine="reference"), 1)
    steps = plant_steps(best, 5001)
    print(f"one 50 s paper flight [best]     adaptive: reference {t_ref:.2f} s wall, {cpu_ref:.2f} s CPU "
          f"({steps / t_ref:,.0f} plant steps/s)")  # fmt: skip
    base = config.load(ROOT / "configs/paper.toml", "best", {"scenario": {"duration_s": args.duration}})
    cfgs = randomized(base, args.vehicles)
    t0, c0 = time.perf_counter(), time.process_time()
    batch = fly_batch(cfgs, Method.ADAPTIVE, engine="kernel")
    t, cpu = time.perf_counter() - t0, time.process_time() - c0
    total = sum(plant_steps(c, int(r)) for c, r in zip(cfgs, batch.rows_flown))
    print(f"{args.vehicles} randomized vehicles x {args.duration:g} s: kernel {t:.2f} s wall ({cpu:.1f} s CPU), "
          f"{total / t / 1e6:.1f} million vehicle-plant-steps/s; per CPU-second {total / cpu / 1e6:.1f} million "
          f"({int(batch.diverged.sum())} diverged)")  # fmt: skip
    few = cfgs[:2]
    t0 = time.perf_counter()
    fly_batch(few, Method.ADAPTIVE, engine="reference")
    t_ref = time.perf_counter() - t0
    ref_rate = sum(plant_steps(c, int(r)) for c, r in zip(few, batch.rows_flown[:2])) / t_ref
    print(f"  reference (one core, 2 of them): {ref_rate / 1e6:.3f} million steps/s; "
          f"the batch would take {total / ref_rate / 60:.1f} min")  # fmt: skip


if __name__ == "__main__":
    main()
