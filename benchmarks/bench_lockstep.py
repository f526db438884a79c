"""The main job's speed: `offboard sim` (the paper's 50 s scenario, PX4 personality, lockstep over
real UDP on loopback, the vehicle in its own process), several variants interleaved run by run so
that they share the machine's load:

- `--airframe python`: the vehicle's plant and inner law in Python (as on main before issue 19);
- `--airframe compiled`: on the kernel (sim/kernel/airframe.py), the default;
- with `--ref REF` (e.g. main): that git ref checked out in a temporary worktree and run the same
  way (its own code, this interpreter and packages), so that today's main is measured beside the
  new code in the same run.

Per variant: the flight's wall time (from "flight started" to "flight complete", the runner's
journal), median and range over the runs; the CPU the runner and the vehicle processes used during
the flight, per control cycle (from /proc, sampled as the journal says the flight started and
ended: on a shared machine this moves with the code more than the wall time does); and Table 2 of
the last run beside the in-process study's. The load average is printed: on a shared 2-core
machine the wall time follows the load more than the code.

    python benchmarks/bench_lockstep.py [--runs 3] [--ref main] [--personality px4]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _flight_wall_s(summary: dict) -> float:
    """From the journal: "flight started" to "flight complete"."""
    t0 = t1 = None
    for e in summary["events"]:
        if e["kind"] == "fly" and e["text"].startswith("flight started"):
            t0 = e["t_s"]
        if e["kind"] == "handover" and e["text"].startswith("flight complete"):
            t1 = e["t_s"]
    if t0 is None or t1 is None:
        raise RuntimeError(f"no complete flight in the journal ({summary.get('outcome')}: {summary.get('reason')})")
    return t1 - t0


_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """utime + stime of a live process, s (/proc/PID/stat)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) * _TICK_S


def fly_once(tree: Path, extra: list[str], personality: str, work: Path) -> dict:
    """One `offboard sim` of `tree`'s code: the flight's wall s and the CPU s the runner and the
    vehicle used during it (sampled from /proc as the journal says the flight started and ended),
    the runner's compute per cycle, Table 2."""
    log = Path(tempfile.mkdtemp(prefix="run-", dir=work))
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "offboard_cli", "sim", "--personality", personality, "--log-dir", str(log),
           "--no-report", *extra]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    vehicle_pid, cpu, tail = None, {}, []
    assert proc.stderr is not None
    for line in proc.stderr:
        tail = (tail + [line])[-20:]
        found = re.search(r"^offboard sim: vehicle ready: .*\(pid (\d+)\)", line)
        if found:
            vehicle_pid = int(found.group(1))
        for key, words in (("start", "flight started"), ("end", "flight complete")):
            if words in line and vehicle_pid is not None and key not in cpu:
                cpu[key] = (_cpu_s(proc.pid), _cpu_s(vehicle_pid))
    if proc.wait(timeout=600) != 0 or len(cpu) != 2:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {''.join(tail)[-1500:]}")
    summary = json.loads((log / "summary.json").read_text())
    shutil.rmtree(log, ignore_errors=True)
    return {
        "flight_wall_s": _flight_wall_s(summary),
        "runner_cpu_s": cpu["end"][0] - cpu["start"][0],
        "vehicle_cpu_s": cpu["end"][1] - cpu["start"][1],
        "compute_cpu_us": 1e6 * summary["timing"]["compute_cpu_s"]["mean"],
        "cycles": summary["scenario_cycles"],
        "metrics": summary["metrics"],
        "in_process": summary.get("in_process"),
    }


def _table2(m: dict) -> str:
    if not m:
        return "(none)"
    sse = ", ".join(f"{1e3 * v:+.3f}" for v in m["steady_state_error_m"])
    return (
        f"RMS {1e3 * m['rms_position_error_m']:.3f} mm, max steady-state error ({sse}) mm, "
        f"yaw {1e3 * m['steady_state_yaw_error_rad']:+.3f} mrad, settling {m['settling_time_s']:.2f} s, "
        f"bound violation {'yes' if m['bound_violation'] else 'no'}"
    )


def _worktree(ref: str, work: Path) -> Path:
    path = work / f"ref-{ref.replace('/', '-')}"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), ref], check=True,
                   capture_output=True)  # fmt: skip
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--ref", default=None, help="also fly this git ref's code (a temporary worktree), e.g. main")
    ap.add_argument("--personality", choices=["px4", "ardupilot"], default="px4")
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench-lockstep-"))
    variants: list[tuple[str, Path, list[str]]] = []
    ref_tree = None
    try:
        if a.ref:
            ref_tree = _worktree(a.ref, work)
            variants.append((f"{a.ref} (git ref, as it is)", ref_tree, []))
        variants += [("this tree, --airframe python", ROOT, ["--airframe", "python"]),
                     ("this tree, --airframe compiled", ROOT, ["--airframe", "compiled"])]  # fmt: skip
        # one flight each first, not counted: numba's on-disk cache and the OS's file cache warm
        for _, tree, extra in variants:
            fly_once(tree, extra, a.personality, work)
        results: dict[str, list[dict]] = {name: [] for name, _, _ in variants}
        loads = []
        for _ in range(a.runs):
            for name, tree, extra in variants:
                loads.append(os.getloadavg()[0])
                results[name].append(fly_once(tree, extra, a.personality, work))
        day = time.strftime("%Y-%m-%d")
        print(f"offboard sim, {a.personality}, lockstep, the 50 s scenario; {a.runs} runs per variant, interleaved; "
              f"load average {min(loads):.1f} to {max(loads):.1f} during the runs ({day})")  # fmt: skip
        for name, _, _ in variants:
            rs = results[name]
            walls = sorted(r["flight_wall_s"] for r in rs)
            wall = statistics.median(walls)
            cycles = rs[-1]["cycles"]

            def per_cycle_us(key: str, rs=rs, cycles=cycles) -> float:
                return 1e6 * statistics.median(r[key] for r in rs) / cycles

            runner_us, vehicle_us = per_cycle_us("runner_cpu_s"), per_cycle_us("vehicle_cpu_s")
            law_us = statistics.median(r["compute_cpu_us"] for r in rs)
            print(f"  {name}: flight wall median {wall:.2f} s ({walls[0]:.2f} to {walls[-1]:.2f}; "
                  f"{50.0 / wall:.1f}x real time, {1e3 * wall / cycles:.3f} ms per cycle); CPU during the flight "
                  f"per cycle: runner {runner_us:.0f} us, vehicle {vehicle_us:.0f} us (the runner's law and "
                  f"encode: {law_us:.0f} us)")  # fmt: skip
            print(f"      Table 2 (last run): {_table2(rs[-1]['metrics'])}")
        ip = results[variants[-1][0]][-1]["in_process"]
        if ip:
            print(f"  in-process study (sim.closed_loop): {_table2(ip)}")
        print("  target: flight wall <= 1.0 s (>= 50x real time) with the same Table 2 as in-process")
    finally:
        if ref_tree is not None:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(ref_tree)], capture_output=True
            )
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
