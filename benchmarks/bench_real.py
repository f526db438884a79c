"""Benchmark: real flights of `offboard fly` on fresh PX4 SITL (SIH) and ArduCopter SITL instances,
one table row per case: outcome, RMS tracking error against the vehicle's estimate, against the
simulator's truth, and the estimate's own error (RMS of estimate - truth), in mm.

Each flight gets a fresh simulator (fresh working dir, default parameters, its own free instance
number and ports; tests/sitl/autopilots.py, the launcher of the SITL tier) and runs the real CLI
as a subprocess: `offboard fly --connect ... --config ... --json .../summary.json --quiet`.
Needs OFFBOARD_SITL_DIR (docs/tutorials/sitl.md, "The real-SITL tier"); run from the repo root:

    OFFBOARD_SITL_DIR=/path/to/sitl python benchmarks/bench_real.py [--only px4|ardupilot]
        [--cases NAME,...] [--repeat N] [--out DIR] [--list]

Cases (--list prints them): PX4 cold boot (the runner started with PX4) with the default preset;
PX4 started 20 s before the runner with each preset of configs/px4-sih.toml and with
--baseline position; PX4 with [fence] enabled; ArduPilot cold boot figure-eight, the compensated
figure-eight, --baseline position, and [fence] enabled with the hover preset (ArduPilot's flights
all start with the simulator: the runner waits for its EKF, ~40 s). --repeat N flies each case N
times (each on a fresh simulator) and prints how many completed, with the median (min..max) of the
completed flights' figures. Progress on stderr, the table (markdown) on stdout. Real time: a PX4
flight takes about a minute, an ArduPilot one about two; flights run one at a time.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # the SITL tier's launcher: tests/sitl/

from sitl import autopilots  # noqa: E402
from sitl.flights import config_with, start_cli  # noqa: E402

PX4_PRESETS = ("figure-eight", "hover", "circle", "figure-eight-predicted", "figure-eight-compensated")
FENCE = "[fence]\nenabled = true"
FLIGHT_TIMEOUT_S = 400.0


@dataclass(frozen=True)
class Case:
    name: str
    kind: str  # px4 | ardupilot
    label: str
    preset: str | None = None  # None: the config's default preset
    baseline: bool = False
    fence: bool = False
    head_start_s: float = 0.0  # the simulator started this long before the runner (0: cold boot)


def cases() -> list[Case]:
    out = [Case("px4-cold", "px4", "PX4 cold boot, default preset")]
    for p in PX4_PRESETS:
        out.append(Case(f"px4-{p}", "px4", f"PX4 +20 s, {p}", preset=p, head_start_s=20.0))
    out += [
        Case("px4-baseline", "px4", "PX4 +20 s, --baseline position", baseline=True, head_start_s=20.0),
        Case("px4-fence", "px4", "PX4 +20 s, [fence], hover", preset="hover", fence=True, head_start_s=20.0),
        Case("ap-cold-figure-eight", "ardupilot", "ArduPilot cold boot, figure-eight", preset="figure-eight"),
        Case("ap-compensated", "ardupilot", "ArduPilot, figure-eight-compensated", preset="figure-eight-compensated"),
        Case("ap-baseline", "ardupilot", "ArduPilot, figure-eight --baseline position", "figure-eight", baseline=True),
        Case("ap-fence-hover", "ardupilot", "ArduPilot, [fence], hover", preset="hover", fence=True),
    ]
    return out


@dataclass
class Result:
    outcome: str
    reason: str
    rms_mm: float | None = None
    truth_mm: float | None = None
    estimate_mm: float | None = None
    wall_s: float | None = None


@dataclass
class Row:
    case: Case
    results: list[Result] = field(default_factory=list)


def say(text: str) -> None:
    print(f"[bench_real {time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)


def _mm(value) -> float | None:
    return None if value is None else 1e3 * float(value)


def fly(case: Case, work: Path) -> Result:
    """One flight of `case` on a fresh simulator in `work`; the simulator stopped afterwards."""
    ap = autopilots.start(case.kind, work, wait=case.head_start_s > 0)
    try:
        if case.head_start_s > 0:
            time.sleep(max(0.0, case.head_start_s - (time.monotonic() - ap.started_at)))
        config = ap.config
        if case.fence:
            config = config_with(ap.config, FENCE, work / "fence.toml")
        args = ["fly", "--connect", ap.connect, "--config", str(config)]
        args += ["--preset", case.preset] if case.preset else []
        args += ["--baseline", "position"] if case.baseline else []
        run = start_cli(args, work / "flight", FLIGHT_TIMEOUT_S)
        try:
            run.wait()
        except TimeoutError as exc:
            return Result("timeout", str(exc))
        s = run.summary
        if s is None:
            return Result(f"exit {run.rc}", f"no summary.json; {run.tail(3)}", wall_s=run.wall_s)
        truth = s.get("truth") or {}
        metrics = s.get("metrics") or {}
        return Result(
            s.get("outcome", "?"),
            s.get("reason", ""),
            _mm(metrics.get("rms_position_error_m")),
            _mm(truth.get("rms_vs_truth_m")),
            _mm(truth.get("estimate_error_rms_m")),
            run.wall_s,
        )
    finally:
        ap.stop()


def _figure(values: list[float | None]) -> str:
    got = [v for v in values if v is not None]
    if not got:
        return "—"
    if len(got) == 1:
        return f"{got[0]:.1f}"
    return f"{statistics.median(got):.1f} ({min(got):.1f}..{max(got):.1f})"


def table(rows: list[Row]) -> str:
    lines = [
        "| case | flight | outcome | RMS vs estimate (mm) | RMS vs truth (mm) | estimate's own error (mm) |",
        "|---|---|---|---|---|---|",
    ]
    notes = []
    for row in rows:
        rs = row.results
        done = [r for r in rs if r.outcome == "completed"]
        outcome = rs[0].outcome if len(rs) == 1 else f"{len(done)}/{len(rs)} completed"
        cells = [_figure([getattr(r, k) for r in done]) for k in ("rms_mm", "truth_mm", "estimate_mm")]
        lines.append(f"| {row.case.name} | {row.case.label} | {outcome} | " + " | ".join(cells) + " |")
        for reason, n in Counter(r.reason for r in rs if r.outcome != "completed").items():
            notes.append(f"- {row.case.name}: {n}x {reason}")
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", choices=autopilots.KINDS, help="only this autopilot's cases")
    p.add_argument("--cases", help="comma-separated case names (see --list)")
    p.add_argument("--repeat", type=int, default=1, metavar="N", help="fly each case N times (default 1)")
    p.add_argument("--out", type=Path, help="keep every flight's folder (simulator log, runner records) here")
    p.add_argument("--list", action="store_true", help="print the case names and exit")
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error("--repeat must be at least 1")
    return args


def selected(args: argparse.Namespace) -> list[Case]:
    chosen = [c for c in cases() if args.only is None or c.kind == args.only]
    if args.cases:
        names = [n.strip() for n in args.cases.split(",") if n.strip()]
        unknown = sorted(set(names) - {c.name for c in cases()})
        if unknown:
            raise SystemExit(f"bench_real: unknown case(s) {', '.join(unknown)}; --list shows them")
        chosen = [c for c in chosen if c.name in names]
    return chosen


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    chosen = selected(args)
    if args.list:
        print("\n".join(f"{c.name:30s} {c.label}" for c in cases()))
        return 0
    for kind in sorted({c.kind for c in chosen}):
        why = autopilots.missing(kind)
        if why:
            print(f"bench_real: {why}", file=sys.stderr)
            return 2
    base = args.out.resolve() if args.out else Path(tempfile.mkdtemp(prefix="bench_real-"))
    rows = [Row(c) for c in chosen]
    try:
        for row in rows:
            for i in range(args.repeat):
                work = base / f"{row.case.name}-{i + 1}"
                say(f"{row.case.name} {i + 1}/{args.repeat}: {row.case.label} ...")
                try:
                    result = fly(row.case, work)
                except autopilots.SitlError as exc:
                    result = Result("not started", str(exc).splitlines()[0])
                row.results.append(result)
                rms = "" if result.rms_mm is None else f", RMS {result.rms_mm:.1f} mm"
                say(f"{row.case.name} {i + 1}/{args.repeat}: {result.outcome}{rms} ({result.reason})")
    except KeyboardInterrupt:
        say("interrupted: the table so far")
    finally:
        if args.out is None:
            shutil.rmtree(base, ignore_errors=True)
        else:
            say(f"flight folders kept in {base}")
    print(table([r for r in rows if r.results]), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
