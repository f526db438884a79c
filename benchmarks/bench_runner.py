"""Benchmark: the offboard loop at 100 Hz and 250 Hz against the simulated vehicle in real time,
and the failsafes' latencies.

For each rate: the simulated PX4 vehicle (its own process, 127.0.0.1, real time, the paper's
scenario with rates.outer_hz = the rate) is flown by the runner for --duration seconds, and the
loop's figures are printed: period mean, p99 and max period jitter, compute per cycle (state in ->
setpoint message encoded), the send itself, and the telemetry age when used.

The same deadline loop with no work at all (a bare select/spin timer on this machine) is measured
first: on a virtual machine whose vCPUs are descheduled by the host that floor, not the runner, can
set the p99 jitter. Both are printed so that the runner's own share is visible.

Then each failsafe (PX4 personality, a fault-injecting UDP proxy in between, as in
tests/test_runner_failsafe.py, which asserts them with margins a host stall cannot break): the
time from the fault to its detection and from detection to the action, on the wall clock.

    python benchmarks/bench_runner.py [--duration 20] [--rates 100,250] [--no-faults | --faults-only] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import select
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # runner_support.dump_toml

from runner_support import MSG_HEARTBEAT, MSG_ODOMETRY, FaultProxy, wait_until, write_config  # noqa: E402

from offboard.config import loading as config  # noqa: E402
from offboard.control.outer_loop import outer_step  # noqa: E402
from offboard.control.types import AttitudeThrustCommand  # noqa: E402
from offboard.link.endpoint import parse_endpoint  # noqa: E402
from offboard.link.link import Link  # noqa: E402
from offboard.link.mav import mavlink  # noqa: E402
from offboard.link.modes import PX4_POSCTL, px4_split_custom_mode  # noqa: E402
from offboard.runner import Outcome, Pacing, Phase, Runner, RunnerSettings  # noqa: E402
from sim.vehicle_process import SimVehicle, free_port  # noqa: E402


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
    from offboard.conversions.thrust_model import ThrustModel
    from offboard.link.mav import mavlink
    from offboard.link.setpoint import encode, setpoint_from_command, thrust_range
    from offboard.link.telemetry import odometry_to_enu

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


def fly_rate(rate_hz: float, duration_s: float, workdir: Path) -> dict:
    cfg_path = write_rate_config(rate_hz, workdir / f"bench-{rate_hz:g}.toml")
    cfg = config.load(cfg_path, "best")
    with SimVehicle("px4", cfg_path, "best", spawn="hover", lockstep=False, log_path=workdir / "vehicle.log") as v:
        link = Link(parse_endpoint(v.connect))
        settings = RunnerSettings.from_config(cfg, rate_hz=rate_hz, duration_s=duration_s, pacing=Pacing.REALTIME)
        runner = Runner(cfg, settings, link)
        result = runner.run()
        compute_cpu_s = runner.timing.compute_cpu_s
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
        "compute_cpu_p50_s": float(np.median(compute_cpu_s)),
        "send_mean_s": t["send_s"]["mean"],
        "telemetry_age_mean_s": t["telemetry_age_s"]["mean"],
        "telemetry_age_p99_s": t["telemetry_age_s"]["p99"],
        "overruns": t["overruns"],
    }


# ---- failsafe latencies -----------------------------------------------------------------------

FAULT_RUNNER = dict(telemetry_max_age_s=0.2, heartbeat_timeout_s=1.2, end_action="hold", failsafe_action="hold")
PUSHED_OUT = dict(  # a growing force disturbance that pushes the vehicle out of the bounds
    force_disturbance_bias_n=[0.0, 0.0, 0.0],
    force_disturbance_amplitude_n=[80.0, 0.0, 0.0],
    force_disturbance_omega_rad_s=0.05,
)


def _posctl_command() -> bytes:
    m = mavlink()
    gcs = m.MAVLink(None, srcSystem=250, srcComponent=190)
    main, sub = px4_split_custom_mode(PX4_POSCTL)
    return gcs.command_long_encode(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0).pack(gcs)


def _non_finite_after(n: int):
    calls = {"n": 0}

    def step(state, ref, params, adaptive, dt):
        calls["n"] += 1
        cmd, adaptive, diag = outer_step(state, ref, params, adaptive, dt)
        if calls["n"] > n:
            cmd = AttitudeThrustCommand(math.nan, cmd.R_enu_from_flu_d, cmd.rate_flu_rad_s_d)
        return cmd, adaptive, diag

    return step


def fly_fault(
    name: str,
    workdir: Path,
    trigger: Callable[[FaultProxy], None] | None = None,
    lockstep: bool = False,
    step_fn=outer_step,
    **sections,
) -> dict:
    """One flight through the proxy; `trigger` 1 s into the scenario. Times in s."""
    cfg_path = write_config(workdir / f"fault-{name}.toml", runner=FAULT_RUNNER, **sections)
    cfg = config.load(cfg_path, "best")
    port = free_port()
    pacing = Pacing.LOCKSTEP if lockstep else Pacing.REALTIME
    with (
        FaultProxy(port) as proxy,
        SimVehicle("px4", cfg_path, "best", spawn="hover", lockstep=lockstep, udp_target_port=proxy.vehicle_side_port),
    ):
        link = Link(parse_endpoint(f"udpin:127.0.0.1:{port}"))
        settings = RunnerSettings.from_config(cfg, pacing=pacing, duration_s=30.0)
        runner = Runner(cfg, settings, link, step_fn=step_fn, handle_signals=False)
        t_fault: dict[str, float] = {}

        def watch() -> None:
            if trigger is not None and wait_until(lambda: runner.phase is Phase.SCENARIO, 30.0):
                time.sleep(1.0)
                t_fault["t"] = time.monotonic()
                trigger(proxy)

        threading.Thread(target=watch, daemon=True).start()
        try:
            result = runner.run()
        finally:
            link.close()
    f = result.fault
    if f is None:
        raise SystemExit(f"bench fault {name}: no failsafe ({result.reason})")
    detected = f.detected_s - (t_fault["t"] - result.t0_monotonic_s) if "t" in t_fault else None
    return {
        "name": name,
        "fault": f.fault.value,
        "fault_to_detected_s": detected,
        "detected_to_action_s": f.latency_s,
        "action": f.action,
        "confirmed": f.confirmed,
    }


def fault_latencies(workdir: Path) -> list[dict]:
    return [
        fly_fault("stale telemetry", workdir, lambda p: p.drop_from_vehicle.add(MSG_ODOMETRY)),
        fly_fault("lost heartbeat", workdir, lambda p: p.drop_from_vehicle.add(MSG_HEARTBEAT)),
        fly_fault("left offboard", workdir, lambda p: p.inject_to_vehicle(_posctl_command())),
        fly_fault("out of bounds", workdir, lockstep=True, plant=PUSHED_OUT),
        fly_fault("non-finite command", workdir, lockstep=True, step_fn=_non_finite_after(150)),
    ]


def print_fault(r: dict) -> None:
    detected = (
        "the cycle it happens" if r["fault_to_detected_s"] is None else f"{1e3 * r['fault_to_detected_s']:.0f} ms"
    )
    print(f"{r['name']:24s} {detected:>22s} {1e3 * r['detected_to_action_s']:15.2f} ms   {r['action']}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="seconds per rate (default 20)")
    p.add_argument("--rates", default="100,250", help="comma-separated setpoint rates, Hz")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--no-faults", action="store_true", help="only the loop timing")
    which.add_argument("--faults-only", action="store_true", help="only the failsafe latencies")
    args = p.parse_args(argv)
    rates = [] if args.faults_only else [float(r) for r in args.rates.split(",")]
    out: dict = {"machine": {}, "runner": [], "faults": []}
    if rates:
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
    if rates:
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
        if not args.no_faults:
            print(f"\n{'failsafe':24s} {'fault -> detected':>22s} {'detected -> action':>18s}   action")
            for r in fault_latencies(Path(tmp)):
                out["faults"].append(r)
                print_fault(r)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
