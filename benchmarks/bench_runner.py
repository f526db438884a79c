"""Benchmark: the offboard loop at 100 Hz and 250 Hz against the simulated vehicle in real time.

For each rate: the simulated PX4 vehicle (its own process, 127.0.0.1, real time, the paper's
scenario with rates.outer_hz = the rate) is flown by the runner for --duration seconds, and the
loop's figures are printed: period mean, p99 and max period jitter, compute per cycle (state in ->
setpoint message encoded), the send itself, and the telemetry age when used.

The same deadline loop with no work at all (a bare select/spin timer on this machine) is measured
first: on a virtual machine whose vCPUs are descheduled by the host that floor, not the runner, can
set the p99 jitter. Both are printed so that the runner's own share is visible.

    python benchmarks/bench_runner.py [--duration 20] [--rates 100,250] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import select
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # runner_support.dump_toml

from offboard import config  # noqa: E402
from offboard.link.link import Link  # noqa: E402
from offboard.link.endpoint import parse_endpoint  # noqa: E402
from offboard.runner import Outcome, Pacing, Runner, RunnerSettings  # noqa: E402
from sim.vehicle_process import SimVehicle  # noqa: E402


def bare_timer(rate_hz: float, duration_s: float) -> dict:
    """The runner's deadline loop (select until 0.3 ms before, then spin) with nothing to do."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    period = 1.0 / rate_hz
    deadline = time.monotonic()
    last = None
    periods = []
    end = deadline + duration_s
    while deadline < end:
        deadline += period
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            if remaining > 0.0004:
                select.select([s], [], [], remaining - 0.0003)
            else:
                while time.monotonic() < deadline:
                    pass
        now = time.monotonic()
        if last is not None:
            periods.append(now - last)
        last = now
    s.close()
    jitter = np.abs(np.asarray(periods) - period)
    return {
        "period_mean_s": float(np.mean(periods)),
        "period_jitter_p99_s": float(np.percentile(jitter, 99)),
        "period_jitter_max_s": float(jitter.max()),
        "cycles": len(periods),
    }


def hot_compute(n: int = 5000) -> float:
    """Seconds per cycle of the cycle's work alone, back to back (warm caches): telemetry
    conversion, the outer law, setpoint conversion and checks, encoding and packing."""
    from offboard.control.outer_loop import Method, outer_step
    from offboard.control.position import PositionAdaptiveState
    from offboard.link.mav import mavlink
    from offboard.link.setpoint import encode, setpoint_from_command, thrust_range
    from offboard.link.telemetry import odometry_to_enu
    from offboard.thrust_model import ThrustModel

    cfg = config.load(ROOT / "configs" / "paper.toml", "best")
    params = cfg.outer_params(Method.ADAPTIVE)
    model = ThrustModel(cfg.model.mass_kg, cfg.model.gravity_m_s2, 0.5)
    rng = thrust_range(model, cfg.limits.thrust_min_n, cfg.limits.thrust_max_n)
    mav = mavlink().MAVLink(None, srcSystem=245, srcComponent=191)
    from offboard.control.types import TranslationalState

    adaptive = PositionAdaptiveState()
    t0 = time.perf_counter()
    for k in range(n):
        pos, vel, _R, _w = odometry_to_enu(
            1, 12, (0.1, 0.2, -0.3), (1.0, 0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.0, 0.0)
        )
        ref = cfg.reference.sample(0.01 * k)
        cmd, adaptive, _d = outer_step(TranslationalState(pos, vel), ref, params, adaptive, 0.01)
        sp = setpoint_from_command(cmd, model, rng, max_tilt_rad=cfg.limits.max_tilt_rad)
        encode(mav, sp, 1, 1, k).pack(mav)
    return (time.perf_counter() - t0) / n


def write_rate_config(rate_hz: float, path: Path) -> Path:
    """configs/paper.toml whose `best` preset runs at rates.outer_hz = rate (the vehicle's period too)."""
    import tomllib

    from runner_support import dump_toml

    with open(ROOT / "configs" / "paper.toml", "rb") as fh:
        doc = tomllib.load(fh)
    doc["presets"]["best"]["rates"] = {"outer_hz": rate_hz, "inner_hz": 1000.0, "plant_hz": 1000.0}
    path.write_text(dump_toml(doc))
    return path


def result_cpu(result) -> list:
    return result.info.get("_compute_cpu_s", [])


def fly_rate(rate_hz: float, duration_s: float, workdir: Path) -> dict:
    cfg_path = write_rate_config(rate_hz, workdir / f"bench-{rate_hz:g}.toml")
    cfg = config.load(cfg_path, "best")
    with SimVehicle("px4", cfg_path, "best", spawn="hover", lockstep=False, log_path=workdir / "vehicle.log") as v:
        link = Link(parse_endpoint(v.connect))
        settings = RunnerSettings.from_config(cfg, rate_hz=rate_hz, duration_s=duration_s, pacing=Pacing.REALTIME)
        runner = Runner(cfg, settings, link)
        result = runner.run()
        result.info["_compute_cpu_s"] = runner.timing.compute_cpu_s
        link.close()
    if result.outcome is not Outcome.COMPLETED:
        raise SystemExit(f"bench at {rate_hz:g} Hz: {result.reason}")
    t = result.timing
    return {
        "rate_hz": rate_hz,
        "cycles": t["cycles"],
        "period_mean_s": t["period_mean_s"],
        "period_jitter_p99_s": t["period_jitter_p99_s"],
        "period_jitter_max_s": t["period_jitter_max_s"],
        "compute_mean_s": t["compute_s"]["mean"],
        "compute_p99_s": t["compute_s"]["p99"],
        "compute_cpu_mean_s": t["compute_cpu_s"]["mean"],
        "compute_cpu_p50_s": float(np.median(result_cpu(result))),
        "send_mean_s": t["send_s"]["mean"],
        "telemetry_age_mean_s": t["telemetry_age_s"]["mean"],
        "telemetry_age_p99_s": t["telemetry_age_s"]["p99"],
        "overruns": t["overruns"],
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="seconds per rate (default 20)")
    p.add_argument("--rates", default="100,250", help="comma-separated setpoint rates, Hz")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    args = p.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    out = {"machine": {}, "runner": []}
    print(
        f"{'loop':24s} {'cycles':>7s} {'period mean':>12s} {'p99 jitter':>11s} {'max jitter':>11s} "
        f"{'compute mean':>13s} {'compute p99':>12s} {'cpu p50':>9s} {'send':>8s} {'telem age p99':>14s}"
    )
    for rate in rates:
        b = bare_timer(rate, min(args.duration, 10.0))
        out["machine"][f"{rate:g}"] = b
        print(
            f"{'bare timer ' + f'{rate:g} Hz':24s} {b['cycles']:7d} {1e3 * b['period_mean_s']:9.3f} ms "
            f"{1e3 * b['period_jitter_p99_s']:8.3f} ms {1e3 * b['period_jitter_max_s']:8.3f} ms"
        )
    hot = hot_compute()
    out["hot_compute_s"] = hot
    print(f"cycle work back to back (warm caches, no I/O): {1e6 * hot:.0f} us per cycle")
    with tempfile.TemporaryDirectory() as tmp:
        for rate in rates:
            r = fly_rate(rate, args.duration, Path(tmp))
            out["runner"].append(r)
            print(
                f"{'runner ' + f'{rate:g} Hz':24s} {r['cycles']:7d} {1e3 * r['period_mean_s']:9.3f} ms "
                f"{1e3 * r['period_jitter_p99_s']:8.3f} ms {1e3 * r['period_jitter_max_s']:8.3f} ms "
                f"{1e6 * r['compute_mean_s']:10.0f} us {1e6 * r['compute_p99_s']:9.0f} us "
                f"{1e6 * r['compute_cpu_p50_s']:6.0f} us "
                f"{1e6 * r['send_mean_s']:5.0f} us {1e3 * r['telemetry_age_p99_s']:11.2f} ms"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
