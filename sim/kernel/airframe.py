"""The simulated vehicle's airframe on the kernel: sim.airframe.Airframe's stepping (`_run`, and
`_run_model` for the identified inner loop) as one compiled call, `airframe_periods`, which flies
the same functions as a batch flight (flight.inner_periods: inner.attitude_law or
inner.identified_step, plant.rk4_step). sim.airframe.CompiledAirframe holds the arrays.

`warm_up` compiles it (or loads numba's on-disk cache) once per process, before the vehicle
answers its first message."""

from __future__ import annotations

import sys
import time
from typing import TextIO

import numpy as np

from sim.kernel.cache import drop_stale_cache
from sim.kernel.flight import AF_SIZE, inner_periods
from sim.kernel.inner import CMD_SIZE
from sim.kernel.jit import entry_kernel
from sim.kernel.layout import INNER_DT, PLANT_DT, SIZE, SUBSTEPS


@entry_kernel
def airframe_periods(p, x, cmd, att, af, ms, line, n: int) -> None:
    """n inner periods holding cmd: x (18, the plant), att (6, the attitude law's estimates),
    af (flight.AF_*), ms (5, 3) and line (4, d, 2) (the identified loop's channels), in place."""
    inner_periods(p, x, cmd, att, af, ms, line, n)


_compiled = False


def warm_up(stream: TextIO | None = sys.stderr) -> float | None:
    """Compile airframe_periods (or load it from the cache) once per process. Writes a line to
    `stream` as it starts compiling and one when it is done, nothing when the cache serves it;
    returns the compile time in s, or None."""
    global _compiled
    if _compiled:
        return None
    from numba.core import event

    drop_stale_cache(airframe_periods)
    started: list[float] = []

    class _Notice(event.Listener):
        def on_start(self, ev) -> None:
            if not started:
                started.append(time.perf_counter())
                if stream is not None:
                    # a whole line now: whoever waits for the vehicle sees that it is compiling
                    stream.write("compiling the vehicle's airframe kernel (once; cached on disk) ...\n")
                    stream.flush()

        def on_end(self, ev) -> None:
            pass

    p = np.zeros(SIZE)
    p[INNER_DT], p[PLANT_DT], p[SUBSTEPS] = 1e-3, 1e-3, 1.0
    with event.install_listener("numba:compile", _Notice()):
        # zero periods: compiles (or loads) both inner laws' loop without stepping anything
        airframe_periods(p, np.zeros(18), np.zeros(CMD_SIZE), np.zeros(6), np.zeros(AF_SIZE),
                         np.zeros((5, 3)), np.zeros((4, 1, 2)), 0)  # fmt: skip
    _compiled = True
    if not started:
        return None
    took = time.perf_counter() - started[0]
    if stream is not None:
        stream.write(f"compiled the vehicle's airframe kernel in {took:.1f} s\n")
        stream.flush()
    return took
