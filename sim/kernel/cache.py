"""numba's on-disk cache of the kernel, kept in step with its sources (plain Python: the batch
(batch.py) and the vehicle's airframe (airframe.py) both call it before they compile or load)."""

from __future__ import annotations

import hashlib
from pathlib import Path

_SOURCES = Path(__file__).resolve().parent
# the modules numba compiles (and the layout whose ints it freezes in): what the cache depends on
_COMPILED = (
    "jit", "layout", "pymath", "linalg", "plant", "inner", "outer", "trajectory", "latency", "flight", "driver",
    "airframe",
)  # fmt: skip


def drop_stale_cache(fly_many) -> None:
    """numba keys a cached function on its own file only, so a caller's cache outlives a change
    in a callee's file: drop the whole kernel's cache when any of its sources changed."""
    path = getattr(getattr(fly_many, "_cache", None), "_cache_path", None)
    if path is None:  # another numba's internals: its own staleness rules then
        return
    cache_dir = Path(path)
    digest = hashlib.sha256()
    for stem in _COMPILED:
        digest.update(stem.encode() + b"\0" + (_SOURCES / f"{stem}.py").read_bytes())
    stamp = cache_dir / "sim-kernel-sources.sha256"
    try:
        if stamp.exists() and stamp.read_text() == digest.hexdigest():
            return
        for f in cache_dir.glob("*.nb[ic]"):
            if f.name.split(".")[0] in _COMPILED:
                f.unlink(missing_ok=True)
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:  # a read-only cache: numba then compiles in memory anyway
        pass
