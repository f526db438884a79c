"""Issue 19's start-up target: `offboard --help` and every `offboard SUB --help` in <= 0.3 s wall,
each in a fresh interpreter (what a user waits for), the median of N runs:

    python benchmarks/bench_startup.py [-n 7] [--compare-ref main]

--compare-ref REF measures the same commands from a temporary `git worktree` of REF (removed
after) in the same run, so the two columns share the machine's load. `python -X importtime -m
offboard_cli --help` says where the time goes.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SUBCOMMANDS = ("sim", "fly", "compare", "campaign", "analyze", "identify", "fleet", "vehicle")
TARGET_S = 0.3


def _commands(tree: Path) -> list[list[str]]:
    """--help and each subcommand's --help, as that tree's parser lists them."""
    out = subprocess.run(
        [sys.executable, "-m", "offboard_cli", "--help"], cwd=tree, capture_output=True, text=True, check=True
    ).stdout
    subs = [s for s in SUBCOMMANDS if f"    {s} " in out or f"    {s}\n" in out]
    return [["--help"]] + [[s, "--help"] for s in subs]


def _median_s(tree: Path, args: list[str], n: int) -> float:
    """Median wall time of `python -m offboard_cli ARGS` from tree (its own code first on the path)."""
    env = {"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"}
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "offboard_cli", *args], cwd=tree, env=env, stdout=subprocess.DEVNULL, check=True
        )
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _worktree(ref: str, where: Path) -> Path:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(where), ref], check=True)
    return where


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-n", type=int, default=7, help="runs per command (median)")
    ap.add_argument("--compare-ref", metavar="REF", help="also measure this git ref (a temporary worktree)")
    args = ap.parse_args()
    base = None
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        try:
            if args.compare_ref:
                base = _worktree(args.compare_ref, Path(tmp) / "base")
            python_s = statistics.median(_time_bare() for _ in range(args.n))
            print(f"python -c pass: {python_s:.3f} s (the interpreter alone)")
            head = f"{'command':<28} {'this tree s':>12}" + (f" {args.compare_ref + ' s':>14}" if base else "")
            print(head)
            worst = 0.0
            for cmd in _commands(ROOT):
                now = _median_s(ROOT, cmd, args.n)
                worst = max(worst, now)
                line = f"{'offboard ' + ' '.join(cmd):<28} {now:>12.3f}"
                if base is not None:
                    line += f" {_median_s(base, cmd, args.n):>14.3f}"
                print(line, flush=True)
            print(f"slowest {worst:.3f} s; target <= {TARGET_S} s: {'met' if worst <= TARGET_S else 'NOT met'}")
        finally:
            if base is not None:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    return 0


def _time_bare() -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    return time.perf_counter() - t0


if __name__ == "__main__":
    sys.exit(main())
