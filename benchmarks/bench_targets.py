"""Issue 8's targets for the controller designed for the autopilot in the loop, measured on the
simulated vehicles that imitate the recorded PX4 SIH and ArduPilot SITL (identified inner loops,
estimate-error models): `python benchmarks/bench_targets.py [--seeds N] [--skip-boot]`

For each autopilot it flies `offboard sim` (lockstep, loopback, a vehicle process per run) with
the `figure-eight-predicted` preset (the controller that flew the recorded real flights) and the
`figure-eight-compensated` preset (compensation of the identified delay and lag, higher gains) for
N seeds of the estimate's error, and prints the RMS of the position error over t >= 10 s against
the estimate and the truth, and the bound violations, next to the recorded baselines (the
autopilot's own position controller on the real autopilots) and the targets: RMS vs estimate at
most a third of the autopilot's own controller's (PX4 SIH <= 135 mm, ArduPilot SITL <= 12 mm), vs
truth on ArduPilot SITL <= 28 mm, no bound violation. Then how much identification error the
compensation tolerates (in-process: the vehicle's delay and lag scaled against the model's), and
the cold boot: the runner started
together with a booting vehicle on the ground (its estimate converging over 3 s, arming refused
until then) flies the compensated figure-eight, and lands, with no intervention.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

PRESETS = ("figure-eight-predicted", "figure-eight-compensated")
AUTOPILOTS = {
    # recorded real flights (README "Flights and what was measured"): the autopilot's own position
    # controller and our runner, RMS over t >= 10 s, m
    "px4": {"config": "px4-sih.toml", "own": 0.408, "own_truth": 0.701, "ours": 0.347, "target": 0.135},
    "ardupilot": {
        "config": "ardupilot-sitl.toml",
        "own": 0.0381,
        "own_truth": 0.0474,
        "ours": 0.0194,
        "target": 0.012,
        "target_truth": 0.028,
    },
}


def with_seed(text: str, preset: str, seed: int) -> str:
    """The config's text with the preset's estimate seed set (a sub-table the preset inherits)."""
    if preset == "figure-eight-predicted":
        return text.replace("estimate_seed = 1", f"estimate_seed = {seed}")
    return text + f"\n[presets.{preset}.vehicle]\nestimate_seed = {seed}\n"


def fly(autopilot: str, text: str, preset: str, tmp: Path, name: str) -> dict:
    cfg = tmp / f"{name}.toml"
    cfg.write_text(text)
    out = tmp / f"{name}.json"
    cmd = [sys.executable, "-m", "offboard_cli", "sim", "--config", str(cfg), "--preset", preset, "--quiet"]
    cmd += ["--personality", autopilot, "--log-dir", str(tmp / name), "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    if proc.returncode != 0:
        raise SystemExit(f"{name}: offboard sim exited {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.read_text())


def row(name: str, runs: list[dict]) -> tuple[float, float, bool]:
    est = [r["truth"]["rms_vs_estimate_m"] for r in runs]
    tru = [r["truth"]["rms_vs_truth_m"] for r in runs]
    violated = any(r["metrics"]["bound_violation"] for r in runs)
    fmt = ", ".join(f"{1e3 * x:.1f}" for x in est)
    mean_est, mean_tru = sum(est) / len(est), sum(tru) / len(tru)
    flag = "YES" if violated else "no"
    print(f"  {name:34s} {fmt:>26s} (mean {1e3 * mean_est:6.1f})  {1e3 * mean_tru:8.1f}  {flag:>9s}")
    return mean_est, mean_tru, violated


def report(autopilot: str, rec: dict, seeds: int, tmp: Path) -> bool:
    text = (ROOT / "configs" / rec["config"]).read_text()
    print(f"{autopilot} ({rec['config']}), mm:{'vs estimate, per seed':>40s} {'':14s}{'vs truth':>8s}  violation")
    results = {}
    for preset in PRESETS:
        runs = [
            fly(autopilot, with_seed(text, preset, k), preset, tmp, f"{autopilot}-{preset}-{k}")
            for k in range(1, seeds + 1)
        ]
        results[preset] = row(preset, runs)
    print(f"  {'recorded: the autopilot own':34s} {1e3 * rec['own']:>26.1f} {'':13s}  {1e3 * rec['own_truth']:8.1f}")
    print(f"  {'recorded: our runner (predicted)':34s} {1e3 * rec['ours']:>26.1f}")
    est, tru, violated = results["figure-eight-compensated"]
    ok = est <= rec["target"] and not violated
    verdict = f"target vs estimate <= {1e3 * rec['target']:.0f} mm: {'met' if est <= rec['target'] else 'NOT met'}"
    if "target_truth" in rec:
        ok = ok and tru <= rec["target_truth"]
        met = "met" if tru <= rec["target_truth"] else "NOT met"
        verdict += f"; vs truth <= {1e3 * rec['target_truth']:.0f} mm: {met}"
    print(f"  {verdict}; bound violations: {'some' if violated else 'none'}\n")
    return ok


def cold_boot(autopilot: str, rec: dict) -> bool:
    """The runner and a booting vehicle started together, the compensated figure-eight, landed."""
    from offboard.config import loading as config
    from offboard.link.endpoint import parse_endpoint
    from offboard.link.link import Link
    from offboard.runner import Outcome, Pacing, Runner, RunnerSettings
    from offboard.runner.phases import Phase
    from sim.vehicle_process import SimVehicle

    path = ROOT / "configs" / rec["config"]
    preset = "figure-eight-compensated"
    cfg = config.load(path, preset)
    with SimVehicle(autopilot, path, preset, spawn="ground", lockstep=True, extra_args=["--boot", "3"]) as v:
        link = Link(parse_endpoint(v.connect))
        try:
            result = Runner(cfg, RunnerSettings.from_config(cfg, pacing=Pacing.LOCKSTEP), link).run()
        finally:
            link.close()
    texts = [e.text for e in result.events]
    waited = any(t.startswith("waiting for the vehicle to be ready") for t in texts)
    landed = any("landed and disarmed" in t for t in texts)
    ok = result.outcome is Outcome.COMPLETED and waited and landed
    t0 = result.scenario_t0_flight_s
    errors = [
        math.dist(r.pos_enu_m, r.pos_ref_enu_m) ** 2
        for r in result.rows
        if t0 is not None and r.phase is Phase.SCENARIO and r.t_flight_s - t0 >= 10.0
    ]
    rms = math.sqrt(sum(errors) / len(errors)) if errors else math.nan
    print(
        f"  cold boot, {autopilot}: {result.outcome.value} ({result.reason}); waited for the boot: {waited}; "
        f"landed and disarmed: {landed}; RMS vs estimate {1e3 * rms:.1f} mm"
    )
    return ok


ROBUSTNESS = ((0.5, 0.5), (1.0, 1.0), (1.5, 1.0), (1.0, 1.5), (1.5, 1.5), (2.0, 1.0), (1.0, 2.0), (2.0, 2.0))


def robustness(autopilot: str, rec: dict) -> None:
    """In-process, no estimate error: the compensated preset keeps its model of the autopilot
    (the identified [inner_loop]) while the vehicle's roll/pitch delay and lag are scaled."""
    import dataclasses

    import numpy as np

    from offboard.config import loading as config
    from offboard.control.outer_loop import Method
    from sim.closed_loop import run

    calm = {"vehicle": {"estimate_error_horizontal_m": 0.0, "estimate_error_vertical_m": 0.0}}
    cfg = config.load(ROOT / "configs" / rec["config"], "figure-eight-compensated", calm)
    cells = []
    for delay_x, lag_x in ROBUSTNESS:
        il = dict(cfg.tables["inner_loop"])
        for axis in ("roll", "pitch"):
            il[f"{axis}_delay_s"] *= delay_x
            il[f"{axis}_time_constant_s"] *= lag_x
        r = run(dataclasses.replace(cfg, tables={**cfg.tables, "inner_loop": il}), Method.ADAPTIVE)
        rec_ = r.record
        t = rec_.column("t")
        e = np.stack([rec_.column(c) - rec_.column(c + "_d") for c in "xyz"], 1)[t >= 10.0]
        rms = 1e3 * float(np.sqrt(np.mean(np.sum(e * e, 1)))) if not r.diverged else float("nan")
        cells.append(f"{delay_x:g}x/{lag_x:g}x {rms:.1f}" + (" (diverged)" if r.diverged else ""))
    print(f"  {autopilot}: vehicle delay/lag vs the model, RMS mm: " + ", ".join(cells))


def replay() -> None:
    """Each recorded PX4 SIH flight's own estimate error (its second link) replayed in-process
    through the identified loop: the closest forecast of a real PX4 SIH (sim.estimate_velocity)."""
    from offboard.config import loading as config
    from sim.estimate_velocity import replay_recorded_estimate

    path = ROOT / "configs" / "px4-sih.toml"
    for flight in ("runner-figure-eight", "native-figure-eight"):
        cells = []
        for preset in PRESETS:
            rms, axes = replay_recorded_estimate(config.load(path, preset), ROOT / "tests/data/px4-sih" / flight)
            cells.append(f"{preset} {1e3 * rms:.1f} mm (x, y, z {', '.join(f'{1e3 * a:.0f}' for a in axes)})")
        print(f"  px4, {flight}'s recorded estimate error: " + "; ".join(cells))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds of the estimate's error per preset (default 3)")
    ap.add_argument("--skip-boot", action="store_true", help="leave out the cold-boot flights")
    args = ap.parse_args()
    ok = True
    with tempfile.TemporaryDirectory() as d:
        for autopilot, rec in AUTOPILOTS.items():
            ok = report(autopilot, rec, args.seeds, Path(d)) and ok
    print("replayed recorded estimate errors (in-process, PX4 SIH's identified loop; target <= 135 mm):")
    replay()
    print("robustness (in-process, no estimate error; the model stays the identified one):")
    for autopilot, rec in AUTOPILOTS.items():
        robustness(autopilot, rec)
    if not args.skip_boot:
        print("cold boot (runner and vehicle started together, --boot 3, from the ground):")
        for autopilot, rec in AUTOPILOTS.items():
            ok = cold_boot(autopilot, rec) and ok
    print(f"\nall targets met: {ok}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
