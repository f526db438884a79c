"""Issue 18's envelope, again: issue 10's 1,000 flights (`best`, seed 2026, mass and inertia +/-30 %,
disturbances 0 to 3x with random phase, start +/-0.5 m, 20 % setpoint loss) with the telemetry
0 to 50 ms late, and the same draws with a tail to 100 ms, flown by the plain law, the
latency-aware law ([latency] aware = true, worst_age_s = the tail's end) and PD (plain and
aware), and the same draws with no latency (the RMS target's yardstick):

    python benchmarks/bench_latency.py [-n 1000] [--workers 2] [--engine kernel] [--keep DIR]

Prints Table 2 with intervals per law, the violations per latency bin (one outer period each,
the sample's age where the law uses it), and the issue's targets: 0 violations at 0 to 50 ms
with the aware law, at most 1 % at 100 ms, its mean RMS within 2 times the no-latency figure of
the same draws. Each campaign is `offboard campaign` (so its report is the CLI's own; --keep
keeps their directories). About 10 s per plain campaign and 1 to 2 min per aware one with the
compiled kernel on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_campaign import ENVELOPE  # noqa: E402  (issue 10's envelope, its latency included)

LATENCY = "link.telemetry_latency_s"


def envelope(latency_dist: str) -> list[str]:
    """The envelope's arguments with the telemetry latency drawn from latency_dist (a constant
    keeps the other draws: every distribution draws one number per flight)."""
    args: list[str] = []
    i = 0
    while i < len(ENVELOPE):
        if ENVELOPE[i] == "--vary" and ENVELOPE[i + 1].startswith(LATENCY + "="):
            args += ["--vary", f"{LATENCY}={latency_dist}"]
            i += 2
            continue
        args.append(ENVELOPE[i])
        i += 1
    return args


def campaign(out: Path, n: int, engine: str, workers: int, latency: str, extra: list[str]) -> dict:
    argv = [sys.executable, "-m", "offboard_cli", "campaign", str(ROOT / "configs" / "paper.toml"), "--preset", "best"]
    argv += ["-n", str(n), "--seed", "2026", "--engine", engine, "--workers", str(workers), *envelope(latency)]
    argv += ["--out", str(out), "--no-plots", "--worst", "3", *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        sys.exit(f"campaign failed: {proc.stderr.strip()[-800:]}")
    doc = json.loads((out / "summary.json").read_text())
    doc["wall_s"] = time.perf_counter() - t0
    return doc


def _ci(d: dict, k: float = 1e3, digits: int = 2) -> str:
    if d["mean"] is None:
        return "-"
    lo, hi = d["ci95"]
    return f"{k * d['mean']:.{digits}f} [{k * lo:.{digits}f}, {k * hi:.{digits}f}]"


def table2(rows: list[tuple[str, dict]]) -> list[str]:
    out = [
        "| law | flights | bound violations [95 % CI] | mean abs(sse) x, y, z mm | settling s | RMS mm |",
        "|---|---|---|---|---|---|",
    ]
    for name, g in rows:
        t = g["table2"]
        bv = t["bound_violation"]
        viol = f"{bv['events']} ({100 * bv['rate']:.1f} %) [{100 * bv['ci95'][0]:.1f}, {100 * bv['ci95'][1]:.1f}] %"
        sse = ", ".join(_ci(t[f"abs_sse_{a}_m"]) for a in "xyz")
        out.append(
            f"| {name} | {g['flights']} | {viol} | {sse} | {_ci(t['settling_time_s'], 1.0)} | {_ci(t['rms_m'])} |"
        )
    return out


def bins(rows: list[tuple[str, dict]]) -> list[str]:
    first = rows[0][1]["by_age"]["bins"]
    head = "| law | " + " | ".join(f"{1e3 * b['from_s']:g} to {1e3 * b['to_s']:g} ms" for b in first) + " |"
    out = [head, "|---|" + "---|" * len(first)]
    for name, g in rows:
        cells = [f"{b['bound_violations']}/{b['flights']}" for b in g["by_age"]["bins"]]
        out.append(f"| {name} violations | " + " | ".join(cells) + " |")
    for name, g in rows:
        mm = lambda v: "-" if v is None else f"{1e3 * v:.3g}"  # noqa: E731
        cells = [f"{mm(b['rms_p50_m'])} / {mm(b['rms_p95_m'])}" for b in g["by_age"]["bins"]]
        out.append(f"| {name} RMS p50 / p95 mm | " + " | ".join(cells) + " |")
    return out


def group(doc: dict, method: str) -> dict:
    return next(g for g in doc["groups"] if g["method"] == method)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=1000)
    ap.add_argument("--engine", default="kernel")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="keep the campaigns' directories here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_s:
        base = args.keep or Path(tmp_s)
        base.mkdir(parents=True, exist_ok=True)
        run = lambda name, latency, extra: campaign(base / name, args.n, args.engine, args.workers, latency, extra)  # noqa: E731
        both = ["--method", "adaptive,pd"]
        ideal = run("no-latency", "0.0", [])
        print(f"no latency (the same draws): {ideal['wall_s']:.0f} s", flush=True)
        results = {}
        for end in (0.05, 0.1):
            dist = f"uniform:0:{end}"
            aware = ["--set", "latency.aware=true", "--set", f"latency.worst_age_s={end}"]
            plain = run(f"plain-{end}", dist, both)
            smart = run(f"aware-{end}", dist, both + aware)
            results[end] = (plain, smart)
            print(f"0 to {1e3 * end:g} ms: plain {plain['wall_s']:.0f} s, aware {smart['wall_s']:.0f} s", flush=True)
        ideal_rms = group(ideal, "adaptive")["table2"]["rms_m"]["mean"]
        for end, (plain, smart) in results.items():
            rows = [
                ("Method 1, plain", group(plain, "adaptive")),
                ("Method 1, latency-aware", group(smart, "adaptive")),
                ("Method 3 (PD), plain", group(plain, "pd")),
                ("Method 3 (PD), latency-aware", group(smart, "pd")),
            ]
            if end == 0.05:
                rows.append(("Method 1, no latency (same draws)", group(ideal, "adaptive")))
            print(f"\n## telemetry 0 to {1e3 * end:g} ms, {args.n} flights, seed 2026\n")
            print("\n".join(table2(rows)))
            print()
            print("\n".join(bins(rows[:4])))
            g = group(smart, "adaptive")
            v, n = g["counts"]["bound_violations"], g["flights"]
            rms = g["table2"]["rms_m"]["mean"]
            need, target = (0, "0") if end == 0.05 else (0.01 * n, "<= 1 %")
            print(
                f"\ntargets, latency-aware Method 1: {v}/{n} bound violations (target {target}:"
                f" {'met' if v <= need else 'not met'}); mean RMS {1e3 * rms:.3f} mm = {rms / ideal_rms:.2f} x the "
                f"no-latency {1e3 * ideal_rms:.3f} mm (target <= 2: {'met' if rms <= 2 * ideal_rms else 'not met'})"
            )


if __name__ == "__main__":
    main()
