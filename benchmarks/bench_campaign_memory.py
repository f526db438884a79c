"""Issue 19's memory target: a campaign's peak RSS flat in its number of flights (a 100,000-flight
campaign within 2 GB), with the same summary as the campaign flown in chunks of 1,000:

    python benchmarks/bench_campaign_memory.py [-n 1000 5000 20000] [--workers 1] [--engine kernel]
                                               [--compare-ref REF] [--no-check]

Each campaign runs as `offboard campaign` in a fresh child process; its peak RSS is the child's
resource.getrusage ru_maxrss (with --workers > 1: the largest single process, the parent or a
worker). Then (unless --no-check) the same campaign with --chunk 1000 and the two summaries are
compared (summary.json without its timing, and every CSV: the table and the worst flights'
records). --compare-ref REF also measures REF's code (a temporary `git worktree`) at the largest
N (--compare-n to choose), in the same run, for the figure before the change, and compares its
summary with this tree's.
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
TARGET_GB = 2.0
RSS_OF_CHILD = (
    "import resource, subprocess, sys; rc = subprocess.run(sys.argv[1:]).returncode; "
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, rc)"
)


def _campaign(tree: Path, n: int, out: Path, args: argparse.Namespace, chunk: int | None) -> tuple[float, float]:
    """(peak RSS GB, wall s) of one `offboard campaign` of n flights from tree, written to out."""
    cmd = [sys.executable, "-m", "offboard_cli", "campaign", "configs/paper.toml", "--flights", str(n), "--seed", "19"]
    cmd += ["--vary", "plant.mass_kg=scale:0.7:1.3", "--vary", "link.telemetry_latency_s=uniform:0:0.05"]
    cmd += [
        "--engine",
        args.engine,
        "--workers",
        str(args.workers),
        "--worst",
        "5",
        "--no-plots",
        "--table",
        "csv",
        "--out",
        str(out),
    ]
    if chunk is not None:
        cmd += ["--chunk", str(chunk)]
    t0 = time.perf_counter()
    env = {"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"}
    done = subprocess.run(
        [sys.executable, "-c", RSS_OF_CHILD, *cmd], cwd=tree, env=env, capture_output=True, text=True, check=True
    )
    wall = time.perf_counter() - t0
    kb, rc = done.stdout.split()[-2:]
    if rc != "0":
        raise SystemExit(f"offboard campaign exited {rc}")
    return int(kb) / 1024**2, wall


def _same_summary(a: Path, b: Path) -> str:
    """ "" if the two outputs agree (summary.json but its timing, every CSV byte for byte), else what differs."""
    docs = [json.loads((d / "summary.json").read_text().replace(str(d), "OUT")) for d in (a, b)]  # records' paths
    for d in docs:
        d.pop("timing", None)
        d.get("campaign", {}).pop("timing", None)
    if docs[0] != docs[1]:
        return "summary.json differs"
    names = sorted(p.relative_to(a) for p in a.rglob("*.csv"))
    if names != sorted(p.relative_to(b) for p in b.rglob("*.csv")):
        return "different CSV files"
    for name in names:
        if (a / name).read_bytes() != (b / name).read_bytes():
            return f"{name} differs"
    return ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-n", type=int, nargs="+", default=[1000, 5000, 20000], help="campaign sizes, flights")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--engine", default="kernel", choices=("kernel", "auto", "reference"))
    ap.add_argument("--compare-ref", metavar="REF", help="also measure this git ref (default: at the largest N)")
    ap.add_argument("--compare-n", type=int, nargs="+", help="the sizes REF flies (default: the largest N)")
    ap.add_argument("--no-check", action="store_true", help="skip the --chunk 1000 run and the comparison")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-campaign-memory-") as tmp:
        print(f"{'flights':>8} {'tree':<12} {'peak RSS GB':>12} {'wall s':>8}  same summary as --chunk 1000")
        rows = []
        for n in args.n:
            out = Path(tmp) / f"n{n}"
            gb, wall = _campaign(ROOT, n, out, args, None)
            same = "(not checked)"
            if not args.no_check:
                ref = Path(tmp) / f"n{n}-chunk1000"
                _campaign(ROOT, n, ref, args, 1000)
                why = _same_summary(out, ref)
                same = "yes" if not why else f"NO: {why}"
            rows.append(gb)
            print(f"{n:>8} {'this':<12} {gb:>12.3f} {wall:>8.1f}  {same}", flush=True)
        if args.compare_ref:
            base = Path(tmp) / "base"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base), args.compare_ref])
            try:
                for n in args.compare_n or [max(args.n)]:
                    gb, wall = _campaign(base, n, Path(tmp) / f"base-n{n}", args, None)
                    same = "(not flown here)"
                    if n in args.n:  # the same campaign flown by REF's code: the same summary?
                        why = _same_summary(Path(tmp) / f"n{n}", Path(tmp) / f"base-n{n}")
                        same = "yes (as this tree's)" if not why else f"NO: {why}"
                    print(f"{n:>8} {args.compare_ref[:12]:<12} {gb:>12.3f} {wall:>8.1f}  {same}", flush=True)
            finally:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
        spread = max(rows) - min(rows)
        print(
            f"peak RSS {min(rows):.3f} to {max(rows):.3f} GB over {min(args.n)} to {max(args.n)} flights "
            f"(spread {spread:.3f} GB); target <= {TARGET_GB} GB at 100,000 flights"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
