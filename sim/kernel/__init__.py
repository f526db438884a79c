"""The compiled closed loop (numba): sim.closed_loop.run, row for row, batched over vehicles.

`fly_batch_kernel` flies what `unsupported_reason` accepts; `available()` says whether numba is
importable; `warm_up` compiles (or loads from numba's on-disk cache) once per process. The
readable Python laws stay the reference; tests/test_kernel.py holds this to them.
"""

from __future__ import annotations

from sim.kernel.batch import KernelFlights, KernelUnavailableError, available, fly_batch_kernel, warm_up
from sim.kernel.pack import unsupported_reason

__all__ = ["KernelFlights", "KernelUnavailableError", "available", "fly_batch_kernel", "unsupported_reason", "warm_up"]
