"""The one place the kernel meets numba: `kernel` for the compiled functions (cached on disk, no
fast-math, so that the floating-point operations happen in the order written, as in CPython) and
`batch_kernel` for the parallel driver."""

from __future__ import annotations

from typing import Any

from numba import njit

# error_model="numpy": a division by zero gives inf/NaN (the laws check for those) instead of
# raising; the reference never divides by zero on a flight it flies (sim.closed_loop's reasons).
# The helpers are called only from compiled code: no CPython or cfunc wrapper to build for them.
_HELPER: dict[str, Any] = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}
kernel = njit(cache=True, nogil=True, error_model="numpy", **_HELPER)
# the hot path's small pieces, inlined by numba where they are called (an un-inlined call passes
# every array as its 7 fields and costs more than the arithmetic of these)
inline_kernel = njit(cache=True, nogil=True, error_model="numpy", inline="always", **_HELPER)
entry_kernel = njit(cache=True, nogil=True, error_model="numpy")  # also callable from Python
batch_kernel = njit(cache=True, nogil=True, parallel=True, error_model="numpy")
