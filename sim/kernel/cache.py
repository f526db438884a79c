"""numba's on-disk cache of sim's kernel, kept in step with its sources (plain Python: the batch
(batch.py) and the vehicle's airframe (airframe.py) both call it before they compile or load).

numba keys a cached function on its own file only, so a caller's cache outlives a change in a
callee's file: the whole kernel's cache is dropped when any of its sources, or the compiled law's
(offboard/kernel, which the kernel calls), changed (offboard.kernel.cache.drop_stale)."""

from __future__ import annotations

from pathlib import Path

from offboard.kernel import cache

_SOURCES = Path(__file__).resolve().parent
# the modules numba compiles here (and the layout whose ints it freezes in)
_COMPILED = ("jit", "layout", "pymath", "linalg", "plant", "inner", "trajectory", "flight", "driver", "airframe")


def drop_stale_cache(dispatcher) -> None:
    """Drop sim/kernel's cached functions (and the compiled law's) whose sources changed;
    dispatcher: any numba function of sim/kernel (its cache directory is the kernel's)."""
    cache.drop_stale_law()
    sources = [_SOURCES / f"{stem}.py" for stem in _COMPILED] + list(cache.SOURCES)
    cache.drop_stale(dispatcher, sources, _COMPILED, "sim-kernel-sources.sha256")
