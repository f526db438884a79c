"""Does the simulated vehicle predict the recorded real flights? `python benchmarks/bench_predict.py
[--seeds N]`

Flies `offboard sim` (lockstep, loopback, a vehicle process per run) with the `figure-eight-predicted`
preset of configs/px4-sih.toml and configs/ardupilot-sitl.toml (the figure-eight, the identified
inner loop, the estimate's error model) for N seeds of the estimate's error, and two variants that
each leave one model out, then prints the RMS of the position error over t >= 10 s against the
estimate (and against the truth, and the estimate's own error) next to the recorded real flights'
(tests/data, the README's "Flights and what was measured"). The issue's target: the prediction
within 30 % of the recorded RMS vs estimate. Then the shape of the estimate's error (estimate minus
truth over t >= 10 s, per axis): its autocorrelation at 1 s and its power fraction below 0.1 Hz,
the predicted (each seed's flight.csv) next to the recorded (tests/data, both PX4 SIH
figure-eights), by the methods of sim/estimate_spectrum.py. For PX4 SIH also each recorded
flight's own estimate error replayed into the preset's in-process loop (sim/estimate_velocity.py).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from offboard.config import loading as config
from offboard.records.analysis import read_flight_csv
from offboard.records.metrics import RMS_FROM_S
from sim.estimate_spectrum import WindowStats, recorded_error_enu_m, resample, window_stats
from sim.estimate_velocity import replay_recorded_estimate

ROOT = Path(__file__).resolve().parent.parent
PRESET = "figure-eight-predicted"
# the recorded runner flights (the README's table, reproduced by `offboard analyze` on tests/data), m
RECORDED = {
    "px4": {
        "config": "px4-sih.toml",
        "data": "px4-sih",
        "flights": ("runner-figure-eight", "native-figure-eight"),
        "vs_estimate": 0.347,
        "runs": "240 to 347",
        # all four recorded runs of our runner on PX4 SIH (the recordings' README); only the 347 mm
        # one has the second link and the truth
        "all_runs": (0.347, 0.240, 0.286, 0.319),
        "vs_truth": 0.815,
        "estimate": 0.533,
    },
    "ardupilot": {
        "config": "ardupilot-sitl.toml",
        "data": "ardupilot-sitl",
        "flights": ("runner-figure-eight", "native-figure-eight"),
        "vs_estimate": 0.0194,
        "runs": "19.4",
        "vs_truth": 0.0374,
        "estimate": 0.0218,
    },
}
TOLERANCE = 0.30
NO_ERROR_MODEL = {"estimate_error_horizontal_m": 0.0, "estimate_error_vertical_m": 0.0}


def variant_config(
    text: str, seed: int | None, inner_loop: str | None, estimate: bool, velocity_true: bool = False
) -> str:
    """The config's text with the preset's [vehicle] line changed: the seed, the inner loop, the
    estimate's error model left out, or only its velocity's error (the velocity true)."""
    pattern = re.compile(r"^(\[presets\.figure-eight-predicted\]\n(?:.*\n)*?)vehicle = \{(.*)\}$", re.M)
    m = pattern.search(text)
    if m is None:
        raise SystemExit(f"no 'vehicle = {{...}}' line in [presets.{PRESET}]")
    keys = (
        [] if not estimate else [k.strip() for k in re.split(r",(?![^\[]*\])", m.group(2)) if k.strip()]
    )  # not in [...]
    if velocity_true:
        keys = [
            k
            for k in keys
            if not k.startswith(("estimate_velocity_error", "estimate_position_correction", "estimate_velocity_noise"))
        ]
    if seed is not None:
        keys = [k for k in keys if not k.startswith("estimate_seed")] + [f"estimate_seed = {seed}"]
    if inner_loop is not None:
        keys.append(f'inner_loop = "{inner_loop}"')
    return text[: m.start()] + m.group(1) + "vehicle = { " + ", ".join(keys) + " }" + text[m.end() :]


def predicted_error_stats(log_dir: Path) -> WindowStats:
    """The shape of a simulated flight's estimate error (its flight.csv's estimate minus x_true...)."""
    table = read_flight_csv(log_dir / "flight.csv")
    if table.truth_enu_m is None:
        raise SystemExit(f"{log_dir}/flight.csv: no truth columns")
    late = table.t_s >= RMS_FROM_S
    return window_stats(resample(table.t_vehicle_s[late], table.pos_enu_m[late] - table.truth_enu_m[late]))


def shape_row(name: str, stats: list[WindowStats]) -> str:
    """acf(1 s) and the power below 0.1 Hz per axis, the mean over `stats`."""
    acf = np.mean([s.acf_1s for s in stats], axis=0)
    low = np.mean([s.low_fraction for s in stats], axis=0)
    return f"{name:58s} {' '.join(f'{a:5.2f}' for a in acf)}   {' '.join(f'{100 * x:4.0f}' for x in low)}"


def fly(autopilot: str, text: str, tmp: Path, name: str) -> dict:
    cfg = tmp / f"{name}.toml"
    cfg.write_text(text)
    out = tmp / f"{name}.json"
    cmd = [sys.executable, "-m", "offboard_cli", "sim", "--config", str(cfg), "--preset", PRESET]
    cmd += ["--personality", autopilot, "--log-dir", str(tmp / name), "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    if proc.returncode != 0:
        raise SystemExit(f"{name}: offboard sim exited {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.read_text())["truth"]


def replay_rows(rec: dict) -> None:
    """PX4 SIH: each recorded flight's own estimate error (position and velocity, tests/data)
    replayed into the in-process loop of the preset (sim/estimate_velocity.py): the figure the
    simulated vehicle gives when its estimate errs exactly as the recorded one did."""
    cfg = config.load(ROOT / "configs" / rec["config"], PRESET, {"vehicle": NO_ERROR_MODEL})
    for flight in rec["flights"]:
        for velocity, what in (("recorded", "as recorded"), ("true", "true"), ("coupled", "e_p' + k e_p")):
            rms, axes = replay_recorded_estimate(cfg, ROOT / "tests" / "data" / rec["data"] / flight, velocity)
            name = f"  {flight}'s error replayed, velocity {what}"
            print(f"{name:58s} {rms * 1e3:12.1f}   (x y z {' '.join(f'{a * 1e3:.0f}' for a in axes)})")


def report(autopilot: str, rec: dict, seeds: int, tmp: Path) -> None:
    """One autopilot's rows: the seeds, the two variants, the recording and the verdict."""
    text = (ROOT / "configs" / rec["config"]).read_text()
    rows = [
        (
            f"{rec['config']} {PRESET}, seed {k}",
            fly(autopilot, variant_config(text, k, None, True), tmp, f"{autopilot}-{k}"),
        )
        for k in range(1, seeds + 1)
    ]
    shapes = [predicted_error_stats(tmp / f"{autopilot}-{k}") for k in range(1, seeds + 1)]
    vs_est = [r["rms_vs_estimate_m"] for _, r in rows]
    paper = fly(autopilot, variant_config(text, 1, "paper", True), tmp, f"{autopilot}-paper")
    exact = fly(autopilot, variant_config(text, None, None, False), tmp, f"{autopilot}-exact")
    rows += [("  the same, the paper's attitude law (seed 1)", paper), ("  the same, the estimate = the truth", exact)]
    if "estimate_velocity_error" in text:
        true_v = fly(autopilot, variant_config(text, 1, None, True, velocity_true=True), tmp, f"{autopilot}-true-v")
        rows.append(("  the same, the velocity estimate true (seed 1)", true_v))
    for name, r in rows:
        figures = (r["rms_vs_estimate_m"], r["rms_vs_truth_m"], r["estimate_error_rms_m"])
        print(f"{name:58s} {figures[0] * 1e3:12.1f} {figures[1] * 1e3:9.1f} {figures[2] * 1e3:9.1f}")
    if rec["data"] == "px4-sih":
        replay_rows(rec)
    recorded = f"  recorded real flight (runs {rec['runs']} mm)"
    print(f"{recorded:58s} {rec['vs_estimate'] * 1e3:12.1f} {rec['vs_truth'] * 1e3:9.1f} {rec['estimate'] * 1e3:9.1f}")
    mean = sum(vs_est) / len(vs_est)
    ratio = mean / rec["vs_estimate"] - 1.0
    verdict = "within" if abs(ratio) <= TOLERANCE else "NOT within"
    print(
        f"  predicted (mean of {len(vs_est)} seeds) {mean * 1e3:.1f} mm: {ratio:+.0%} of the recorded, {verdict} 30 %"
    )
    if "all_runs" in rec:
        runs_mean = sum(rec["all_runs"]) / len(rec["all_runs"])
        ratio = mean / runs_mean - 1.0
        verdict = "within" if abs(ratio) <= TOLERANCE else "NOT within"
        n = len(rec["all_runs"])
        print(f"  ... and {ratio:+.0%} of the mean of all {n} recorded runs ({runs_mean * 1e3:.0f} mm), {verdict} 30 %")
    print(f"  the estimate's error, x y z: {'autocorrelation at 1 s':>29s}   power below 0.1 Hz (%)")
    print(shape_row(f"    predicted (mean of {len(shapes)} seeds)", shapes))
    for flight in rec["flights"]:
        recorded_shape = window_stats(recorded_error_enu_m(ROOT / "tests" / "data" / rec["data"] / flight))
        print(shape_row(f"    recorded {rec['data']}/{flight}", [recorded_shape]))
    print()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds of the estimate's error per autopilot (default 3)")
    args = ap.parse_args()
    print(f"{'run':58s} {'vs estimate':>12s} {'vs truth':>9s} {'estimate':>9s}  (mm; RMS over t >= 10 s)")
    with tempfile.TemporaryDirectory() as d:
        for autopilot, rec in RECORDED.items():
            report(autopilot, rec, args.seeds, Path(d))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
