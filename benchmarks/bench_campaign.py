"""Issue 10's campaign targets: the 1,000-flight envelope of item 4, end to end, on the local
cores and on a local 2-worker Dask cluster (started here, on 127.0.0.1, stopped by PID):

    python benchmarks/bench_campaign.py [--engine kernel] [-n 1000] [--workers 2] [--no-dask]

Prints each run's timing (plan, flying, report, total: the report's own figures) and whether the
two tables are equal, next to the targets: the 1,000 flights in <= 20 s wall on 2 cores from a
warm cache (the compiled kernel's; the reference engine takes ~6 min on a quiet machine), and the
Dask run within 1.5 times the local one.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TAU = "6.283185307179586"
ENVELOPE = [
    "--vary", "plant.mass_kg=scale:0.7:1.3",
    *(a for i in range(3) for a in ("--vary", f"plant.inertia_kg_m2[{i}]=scale:0.7:1.3")),
    "--vary", "plant.force_disturbance_bias_n=scale:0:3", "--vary", "plant.force_disturbance_amplitude_n=scale:0:3",
    "--vary", f"plant.force_disturbance_phase_rad=uniform:0:{TAU}",
    "--vary", "plant.torque_disturbance_bias_n_m=scale:0:3",
    "--vary", "plant.torque_disturbance_amplitude_n_m=scale:0:3",
    "--vary", f"plant.torque_disturbance_phase_rad=uniform:0:{TAU}",
    *(a for i in range(3) for a in ("--vary", f"scenario.initial_position_m[{i}]=uniform:-0.5:0.5")),
    "--vary", "link.telemetry_latency_s=uniform:0:0.05", "--link", "setpoint_loss=0.2",
]  # fmt: skip


def campaign(out: Path, n: int, engine: str, extra: list[str]) -> dict:
    argv = [sys.executable, "-m", "offboard_cli", "campaign", str(ROOT / "configs" / "paper.toml"), "--preset", "best"]
    argv += ["-n", str(n), "--seed", "2026", "--engine", engine, *ENVELOPE, "--out", str(out), "--no-plots", *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"campaign failed: {proc.stderr.strip()[-500:]}")
    doc = json.loads((out / "summary.json").read_text())
    return {"wall_s": wall, **doc["timing"], "counts": doc["groups"][0]["counts"], "table": out / "flights.parquet"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_cluster(tmp: Path, workers: int) -> tuple[str, list[subprocess.Popen]]:
    dask = str(Path(sys.executable).with_name("dask"))
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=tmp)]  # fmt: skip
    address = f"tcp://127.0.0.1:{port}"
    for i in range(workers):
        argv = [dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard"]
        argv += ["--local-directory", str(tmp / f"w{i}")]
        procs.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=tmp))
    from distributed import Client

    with Client(address, timeout=60) as client:
        client.wait_for_workers(workers, timeout=60)
    return address, procs


def stop(procs: list[subprocess.Popen]) -> None:
    for group in (procs[1:], procs[:1]):  # workers, then the scheduler, each by its PID
        for p in group:
            p.terminate()
        for p in group:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def same_table(a: Path, b: Path) -> bool:
    from sim.campaign.report import read_table

    ta, tb = read_table(a), read_table(b)
    nan = lambda v: isinstance(v, float) and math.isnan(v)  # noqa: E731
    return ta.keys() == tb.keys() and all(x == y or (nan(x) and nan(y)) for k in ta for x, y in zip(ta[k], tb[k]))


def line(name: str, r: dict) -> str:
    c = r["counts"]
    return (
        f"{name:>6}: total {r['total_s']:.1f} s (plan {r['plan_s']:.1f}, flying {r['fly_s']:.1f}, report "
        f"{r['report_s']:.1f}; process {r['wall_s']:.1f} s), {c['divergences']} divergences"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=1000)
    ap.add_argument("--engine", default="reference")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-dask", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        local = campaign(tmp / "local", args.n, args.engine, ["--workers", str(args.workers)])
        print(line("local", local))
        if args.n == 1000:
            print(f"target: 1,000 flights <= 20 s end to end: {'met' if local['total_s'] <= 20 else 'not met'}")
        else:
            print("(the targets are for -n 1000)")
        if args.no_dask:
            return
        address, procs = start_cluster(tmp, args.workers)
        try:
            remote = campaign(tmp / "dask", args.n, args.engine, ["--scheduler", address])
        finally:
            stop(procs)
        print(line("dask", remote))
        ratio = remote["total_s"] / local["total_s"]
        print(f"target: Dask within 1.5x of local: {ratio:.2f}x, {'met' if ratio <= 1.5 else 'not met'}")
        print(f"the same table: {same_table(local['table'], remote['table'])}")


if __name__ == "__main__":
    main()
