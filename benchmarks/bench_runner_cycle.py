"""Benchmark: the runner's CPU per cycle (the summary's compute_cpu_s: state in -> setpoint
encoded) with the readable Python law (`--law python`, today's main) beside the compiled one
(`--law compiled`) in the same run, for the plain law, `[compensation]` and `[latency] aware`.

Each flight: the simulated PX4 vehicle (its own process, 127.0.0.1, real time) at 100 Hz, the
runner in real time for --duration seconds of scenario, configs/px4-sih.toml: `figure-eight`
(plain), `figure-eight-compensated` ([compensation]) and `figure-eight` with [latency] aware.
The flights alternate law by law so that a change in the machine's load hits both. Also the
compile time (a fresh cache) and the load from numba's on-disk cache, each in a fresh process.
The target (issue 19): with [compensation] <= 100 us mean and <= 300 us p99.

    python benchmarks/bench_runner_cycle.py [--duration 15] [--repeat 1] [--no-compile] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from runner_support import write_config  # noqa: E402

from offboard.config import loading as config  # noqa: E402
from offboard.link.endpoint import parse_endpoint  # noqa: E402
from offboard.link.link import Link  # noqa: E402
from offboard.runner import Law, Outcome, Pacing, Runner, RunnerSettings  # noqa: E402
from sim.vehicle_process import SimVehicle  # noqa: E402

PX4 = ROOT / "configs" / "px4-sih.toml"
CASES = (  # (name, preset, extra config tables)
    ("plain", "figure-eight", {}),
    ("compensated", "figure-eight-compensated", {}),
    ("latency-aware", "figure-eight", {"latency": {"aware": True, "worst_age_s": 0.05, "setpoint_delay_s": 0.01}}),
)


def fly(cfg_path: Path, preset: str, law: Law, duration_s: float, workdir: Path) -> dict:
    cfg = config.load(cfg_path, preset)
    with SimVehicle("px4", cfg_path, preset, spawn="hover", lockstep=False, log_path=workdir / "vehicle.log") as v:
        link = Link(parse_endpoint(v.connect))
        try:
            settings = RunnerSettings.from_config(cfg, pacing=Pacing.REALTIME, duration_s=duration_s, law=law)
            result = Runner(cfg, settings, link, handle_signals=False).run()
        finally:
            link.close()
    if result.outcome is not Outcome.COMPLETED:
        raise SystemExit(f"{preset} --law {law.value}: {result.reason}")
    t = result.timing
    return {
        "cycles": t["cycles"],
        "cpu_mean_s": t["compute_cpu_s"]["mean"],
        "cpu_p99_s": t["compute_cpu_s"]["p99"],
        "wall_mean_s": t["compute_s"]["mean"],
        "wall_p99_s": t["compute_s"]["p99"],
        "overruns": t["overruns"],
    }


def compile_times() -> dict:
    """The compiled law's first compile (a fresh copy of offboard/kernel: an empty cache) and its
    load from the cache that compile left, each in a fresh process (import included)."""
    code = (
        "import time; t = time.perf_counter(); from offboard.kernel import law; law.warm_up(None); "
        "print(time.perf_counter() - t)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        pkg = Path(tmp) / "offboard"
        shutil.copytree(ROOT / "offboard", pkg, ignore=shutil.ignore_patterns("__pycache__"))
        env = {**os.environ, "PYTHONPATH": tmp}
        out = {}
        for name in ("first_compile_s", "cached_load_s"):
            p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp)
            if p.returncode != 0:
                raise SystemExit(p.stderr)
            out[name] = float(p.stdout.strip().splitlines()[-1])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=15.0, help="seconds of scenario per flight (default 15)")
    p.add_argument("--repeat", type=int, default=1, help="flights per case and law (default 1)")
    p.add_argument("--no-compile", action="store_true", help="skip the compile / cache-load measurement")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    args = p.parse_args(argv)
    out: dict = {"load_average": os.getloadavg(), "flights": []}
    if not args.no_compile:
        out["compile"] = compile_times()
        c = out["compile"]
        print(f"compiled law: first compile {c['first_compile_s']:.1f} s, from the cache {c['cached_load_s']:.2f} s")
    print(f"load average at the start {out['load_average'][0]:.2f}")
    print(f"{'case':14s} {'law':9s} {'cycles':>7s} {'cpu mean':>10s} {'cpu p99':>10s} {'wall mean':>10s} "
          f"{'wall p99':>10s} {'overruns':>9s}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name, preset, extra in CASES:
            cfg_path = write_config(work / f"{name}.toml", PX4, **extra) if extra else PX4
            for _ in range(args.repeat):
                for law in (Law.PYTHON, Law.COMPILED):
                    r = {"case": name, "law": law.value, **fly(cfg_path, preset, law, args.duration, work)}
                    out["flights"].append(r)
                    us = [f"{1e6 * r[k]:7.0f} us" for k in ("cpu_mean_s", "cpu_p99_s", "wall_mean_s", "wall_p99_s")]
                    print(f"{name:14s} {law.value:9s} {r['cycles']:7d} {' '.join(us)} {r['overruns']:9d}", flush=True)
    out["load_average_end"] = os.getloadavg()
    print(f"load average at the end {out['load_average_end'][0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
