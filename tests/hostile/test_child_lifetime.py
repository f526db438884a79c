"""Faults in our own process (issue 17, item 4): every process we start dies with its parent.

SIGKILL of `offboard sim` left its vehicle process running for ever (its own session, nobody to stop
it). Every child we start now calls sim.parent_death.die_with_parent: PR_SET_PDEATHSIG (SIGTERM)
when the spawning thread is the main thread, os.getppid() checked after it (the race of a parent
already gone), and a watch thread polling os.getppid() (the portable way, and the one for a child
started from another thread, whose death signal would come when that thread ends). The children:
the vehicle of `offboard sim`, the vehicles of `offboard sim --vehicles N`, a campaign's pool
workers (and what multiprocessing starts beside them). Each command is started for real, SIGKILLed
while its children run, and every child must be gone within DEADLINE_S. A child is found by the PID
the command prints or from /proc; it is "gone" once its /proc entry is, is a zombie, or belongs to
another process (a start time that differs). Whatever survives is SIGKILLed by its PID at the end.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from runner_support import ROOT

from sim.parent_death import GRACE_S, POLL_S

pytestmark = [pytest.mark.timeout(120), pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")]

# the design's bound (sim.parent_death): the watch's poll, then SIGTERM's grace before the hard exit,
# and scheduling. Measured 0.2-0.3 s for a vehicle, 0.02 s for the campaign's workers; once, in a
# full run of the suite, one of `sim --vehicles 2`'s vehicles was still there after 2 s (the cause
# not found: within the design's bound, so taken as such, not as a pass of a tighter claim)
DEADLINE_S = POLL_S + GRACE_S + 0.9


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, parent pid, start time in clock ticks) of a process, None when there is none."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    fields = text[text.rindex(")") + 2 :].split()
    return fields[0], int(fields[1]), int(fields[19])


class Tracked:
    """Processes known by PID and start time (a PID reused by another process is not ours)."""

    def __init__(self):
        self.started: dict[int, int] = {}

    def add(self, pid: int) -> None:
        st = _stat(pid)
        assert st is not None, f"pid {pid} is not running"
        self.started[pid] = st[2]

    def alive(self) -> list[int]:
        out = []
        for pid, start in self.started.items():
            st = _stat(pid)
            if st is not None and st[2] == start and st[0] not in "ZX":
                out.append(pid)
        return out

    def gone_within(self, timeout_s: float) -> float:
        """Seconds until none is alive (AssertionError after timeout_s)."""
        t0 = time.monotonic()
        while self.alive():
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError(f"still running {timeout_s:g} s after their parent's death: {self.alive()}")
            time.sleep(0.02)
        return time.monotonic() - t0

    def kill_survivors(self) -> None:
        for pid in self.alive():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _descendants(pid: int) -> list[int]:
    """Every process below `pid` now (from /proc's parent pids)."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (st := _stat(int(entry))) is not None:
            parents[int(entry)] = st[1]
    out, frontier = [], [pid]
    while frontier:
        p = frontier.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out += kids
        frontier += kids
    return out


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "offboard_cli", *args],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


def _pids_from_stderr(proc: subprocess.Popen, n: int, then: str, timeout_s: float = 60.0) -> list[int]:
    """The first n "(pid N)" of the command's stderr, read on until a line containing `then`."""
    assert proc.stderr is not None
    pids: list[int] = []
    deadline = time.monotonic() + timeout_s
    for line in iter(proc.stderr.readline, ""):
        pids += [int(m) for m in re.findall(r"\(pid (\d+)\)", line)][: n - len(pids)]
        if len(pids) == n and then in line:
            return pids
        assert time.monotonic() < deadline, f"no {then!r} within {timeout_s:g} s"
    raise AssertionError(f"the command ended first (code {proc.wait()}), pids {pids}")


def _kill(proc: subprocess.Popen) -> None:
    proc.kill()
    proc.wait(timeout=10)
    if proc.stderr is not None:
        proc.stderr.close()


def test_sigkill_of_offboard_sim_ends_its_vehicle(tmp_path):
    """Killed once the scenario flies (lockstep: the 40 s scenario takes several seconds)."""
    tracked = Tracked()
    proc = _start(["sim", "--lockstep", "--log-dir", str(tmp_path / "log")], ROOT)
    try:
        (vehicle,) = _pids_from_stderr(proc, 1, "flight started")
        tracked.add(vehicle)
        _kill(proc)
        tracked.gone_within(DEADLINE_S)
    finally:
        if proc.poll() is None:
            _kill(proc)
        tracked.kill_survivors()


def test_sigkill_of_offboard_sim_with_several_vehicles_ends_them_all(tmp_path):
    tracked = Tracked()
    args = ["sim", "--vehicles", "2", "--free-ports", "--lockstep", "--log-dir", str(tmp_path / "log")]
    proc = _start(args, ROOT)
    try:
        for pid in _pids_from_stderr(proc, 2, "vehicle 1:"):  # both ready; the runners connecting
            tracked.add(pid)
        assert len(tracked.alive()) == 2
        _kill(proc)
        tracked.gone_within(DEADLINE_S)
    finally:
        if proc.poll() is None:
            _kill(proc)
        tracked.kill_survivors()


def test_sigkill_of_a_campaign_ends_its_workers(tmp_path):
    """Two pool workers (spawned) and multiprocessing's resource tracker: all gone."""
    tracked = Tracked()
    args = ["campaign", "configs/paper.toml", "-n", "60", "--set", "scenario.duration_s=3", "--workers", "2"]
    args += ["--vary", "plant.mass_kg=scale:0.9:1.1", "--no-plots", "--out", str(tmp_path / "c")]
    proc = _start(args, ROOT)
    try:
        deadline = time.monotonic() + 60.0
        workers: list[int] = []
        while len(workers) < 2:
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline, "no workers"
            time.sleep(0.1)
            workers = [p for p in _descendants(proc.pid) if b"spawn_main" in _cmdline(p)]
        time.sleep(0.3)  # importing (one killed before its initializer ends at it: the getppid check)
        for pid in _descendants(proc.pid):
            tracked.add(pid)
        assert len(tracked.started) >= 2
        _kill(proc)
        tracked.gone_within(DEADLINE_S)
    finally:
        if proc.poll() is None:
            _kill(proc)
        tracked.kill_survivors()


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


# ---- the mechanism: the race, and a child started from a thread that ends ---------------------

CHILD = "from sim.parent_death import die_with_parent; import time; die_with_parent(); time.sleep(60)"


def _parent_script(body: str) -> str:
    """A parent process that starts CHILD as told, prints the child's PID, then does `body`'s rest."""
    return textwrap.dedent(
        f"""
        import os, subprocess, sys, threading, time
        from sim.parent_death import child_env
        def start():
            global child
            child = subprocess.Popen([sys.executable, "-c", {CHILD!r}], env=child_env(), cwd={str(ROOT)!r})
        {body}
        """
    )


def _run_parent(body: str) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, "-c", _parent_script(body)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.strip().isdigit(), line
    return proc, int(line)


def test_a_child_whose_parent_died_before_it_watched_ends_at_once():
    """The parent exits the moment the child is started: the child's death signal is set after its
    parent is gone (no signal will come), and its os.getppid() check ends it."""
    tracked = Tracked()
    proc, child = _run_parent("start(); print(child.pid, flush=True); os._exit(0)")
    try:
        proc.wait(timeout=10)
        st = _stat(child)
        if st is not None:
            tracked.started[child] = st[2]
            tracked.gone_within(DEADLINE_S + 1.0)  # its interpreter's start-up, then the check
    finally:
        proc.stdout.close()
        tracked.kill_survivors()


def test_a_child_started_from_a_thread_outlives_the_thread_not_the_process():
    """PDEATHSIG would fire when the spawning thread ends: a child started from a worker thread must
    live on after that thread, and still die with the process (the watch thread)."""
    tracked = Tracked()
    body = "t = threading.Thread(target=start); t.start(); t.join(); print(child.pid, flush=True); time.sleep(60)"
    proc, child = _run_parent(body)
    try:
        tracked.add(child)
        time.sleep(1.0)  # the thread that started it has ended; it is still running
        assert tracked.alive() == [child]
        _kill(proc)
        took_s = tracked.gone_within(DEADLINE_S)
        assert took_s < DEADLINE_S
    finally:
        if proc.poll() is None:
            _kill(proc)
        proc.stdout.close()
        tracked.kill_survivors()
