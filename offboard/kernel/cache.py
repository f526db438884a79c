"""numba's on-disk cache, kept honest: numba keys a cached function on its own file only, so a
caller's cache outlives a change in a callee's file. `drop_stale` drops every cached function of
a directory when the hash of the sources they are compiled from changed."""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path

HERE = Path(__file__).resolve().parent
# the compiled law's modules (and the layout whose ints numba freezes in)
_STEMS = ("jit", "layout", "pymath", "linalg", "outer", "latency", "compensation", "trajectory", "setpoint", "steps")
SOURCES = tuple(HERE / f"{stem}.py" for stem in _STEMS)


def drop_stale(dispatcher, sources: Iterable[Path], stems: Iterable[str], stamp: str) -> None:
    """Drop the cached functions of `stems` in the cache directory of `dispatcher` (a numba
    function) when the sources' hash is not the one stamped there."""
    path = getattr(getattr(dispatcher, "_cache", None), "_cache_path", None)
    if path is None:  # another numba's internals: its own staleness rules then
        return
    cache_dir = Path(path)
    digest = hashlib.sha256()
    for src in sources:
        digest.update(src.name.encode() + b"\0" + src.read_bytes())
    stamp_file = cache_dir / stamp
    names = set(stems)
    try:
        if stamp_file.exists() and stamp_file.read_text() == digest.hexdigest():
            return
        for f in cache_dir.glob("*.nb[ic]"):
            if f.name.split(".")[0] in names:
                f.unlink(missing_ok=True)
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp_file.write_text(digest.hexdigest())
    except OSError:  # a read-only cache: numba then compiles in memory anyway
        pass


def drop_stale_law() -> None:
    """drop_stale for the compiled law's own cache (offboard/kernel/__pycache__)."""
    from offboard.kernel.outer import outer_step

    drop_stale(outer_step, SOURCES, _STEMS, "offboard-kernel-sources.sha256")


#


def timed_compile(run, stream, what: str, whole_lines: bool = False) -> float | None:
    """run() with numba's compile events watched: "compiling <what> (once; cached on disk) ..." to
    stream (anything with write and flush, or None) when the first compile starts, and the time
    it took (s, returned) once run() is done; None (nothing written) when the cache served it all.
    whole_lines: the notice is a line of its own, and "compiled <what> in 7.1 s" another (for a
    parent that reads its child's output line by line, sim.vehicle_process)."""
    import time

    from numba.core import event

    started: list[float] = []

    class _Notice(event.Listener):
        def on_start(self, ev) -> None:
            if not started:
                started.append(time.perf_counter())
                if stream is not None:
                    stream.write(f"compiling {what} (once; cached on disk) ..." + ("\n" if whole_lines else ""))
                    stream.flush()

        def on_end(self, ev) -> None:
            pass

    with event.install_listener("numba:compile", _Notice()):
        run()
    if not started:
        return None
    took = time.perf_counter() - started[0]
    if stream is not None:
        stream.write(f"compiled {what} in {took:.1f} s\n" if whole_lines else f" {took:.1f} s\n")
        stream.flush()
    return took
