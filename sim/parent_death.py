"""A child process dies with its parent, however the parent dies (SIGKILL and the OOM killer too).

The parent names itself in the child's environment (`child_env`: PARENT_PID_ENV, and whether the
spawning thread is the main thread); the child calls `die_with_parent()` first thing (the simulated
vehicle's `python -m sim`, a campaign's pool workers through their initializer). Then:

- Linux: prctl(PR_SET_PDEATHSIG, SIGTERM), so the kernel sends SIGTERM the moment the parent goes.
  The kernel's "parent" is the *thread* that forked the child: a child spawned from a thread that
  ends before the process would be killed early, so the death signal is asked for only when the
  spawning thread was the main thread (the parent says so); after setting it, os.getppid() is
  compared with the parent's PID to close the race of a parent that died before the prctl (the
  child was then already re-parented, and no signal would come).
- Everywhere (the portable way, and a second line on Linux): a daemon thread polls os.getppid()
  every POLL_S; once the parent has changed, it sends SIGTERM to its own process (the vehicle
  stops cleanly on it and saves its signing state) and, should that not end it within GRACE_S,
  exits hard.

SIGTERM rather than SIGKILL: the child's own handler runs (the vehicle's `stop`). A child started
without PARENT_PID_ENV (by hand, `offboard vehicle` in a terminal) is left alone.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Mapping

PARENT_PID_ENV = "OFFBOARD_PARENT_PID"
PDEATHSIG_ENV = "OFFBOARD_PARENT_DEATHSIG"  # "1": the spawning thread lives as long as the process
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
POLL_S = 0.1
GRACE_S = 3.0  # after SIGTERM, then a hard exit


def child_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """`env` (default: this process's) naming this process as the parent of a child to be started
    from the calling thread."""
    out = dict(os.environ if env is None else env)
    out[PARENT_PID_ENV] = str(os.getpid())
    out[PDEATHSIG_ENV] = "1" if threading.current_thread() is threading.main_thread() else "0"
    return out


def die_with_parent(parent_pid: int | None = None, deathsig: bool | None = None) -> bool:
    """In the child: arrange to get SIGTERM when `parent_pid` (default: the environment's, removed
    from it so that our own children do not inherit it) dies. False when there is no parent to
    watch. A parent already gone gets the child SIGTERM now."""
    if parent_pid is None:
        text = os.environ.pop(PARENT_PID_ENV, "")
        flag = os.environ.pop(PDEATHSIG_ENV, "0")
        if not text.isdigit():
            return False
        parent_pid = int(text)
        if deathsig is None:
            deathsig = flag == "1"
    if parent_pid <= 1:
        return False
    if deathsig and sys.platform.startswith("linux"):
        _set_pdeathsig(signal.SIGTERM)
    threading.Thread(target=_watch, args=(parent_pid,), name="parent-watch", daemon=True).start()
    if os.getppid() != parent_pid:  # it died before the prctl: no signal will come
        os.kill(os.getpid(), signal.SIGTERM)
    return True


def _set_pdeathsig(sig: int) -> bool:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False  # no prctl here: the watch thread alone


def _watch(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(GRACE_S)
    os._exit(128 + signal.SIGTERM)  # the SIGTERM handler did not end the process


def pool_initializer(parent_pid: int, deathsig: bool) -> None:
    """A multiprocessing pool's initializer: the worker dies with the process that made the pool
    (initargs: that process's PID and whether the pool is made from its main thread)."""
    die_with_parent(parent_pid, deathsig)


def pool_initargs() -> tuple[int, bool]:
    """`pool_initializer`'s arguments, in the process making the pool."""
    return os.getpid(), threading.current_thread() is threading.main_thread()
