"""The one place the kernel meets numba: `kernel` for the compiled functions (cached on disk, no
fast-math, so that the floating-point operations happen in the order written, as in CPython) and
`batch_kernel` for the parallel driver."""

from __future__ import annotations

from numba import njit

# error_model="numpy": a division by zero gives inf/NaN (the laws check for those) instead of
# raising; the reference never divides by zero on a flight it flies (sim.closed_loop's reasons).
kernel = njit(cache=True, nogil=True, error_model="numpy")
batch_kernel = njit(cache=True, nogil=True, parallel=True, error_model="numpy")
