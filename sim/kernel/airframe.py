"""The simulated vehicle's airframe on the kernel: sim.airframe.Airframe's stepping (`_run`, and
`_run_model` for the identified inner loop) as one compiled call, `airframe_periods`, which flies
the same functions as a batch flight (flight.inner_periods: inner.attitude_law or
inner.identified_step, plant.rk4_step). sim.airframe.CompiledAirframe holds the arrays.

`warm_up` compiles it (or loads numba's on-disk cache) once per process, before the vehicle
answers its first message."""

from __future__ import annotations

import sys
from typing import TextIO

import numpy as np

from offboard.kernel.cache import timed_compile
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
    drop_stale_cache(airframe_periods)
    p = np.zeros(SIZE)
    p[INNER_DT], p[PLANT_DT], p[SUBSTEPS] = 1e-3, 1e-3, 1.0

    def exercise() -> None:  # zero periods: compiles (or loads) both inner laws' loop, steps nothing
        airframe_periods(p, np.zeros(18), np.zeros(CMD_SIZE), np.zeros(6), np.zeros(AF_SIZE),
                         np.zeros((5, 3)), np.zeros((4, 1, 2)), 0)  # fmt: skip

    # whole lines: whoever waits for the vehicle sees that it is compiling (sim.vehicle_process)
    took = timed_compile(exercise, stream, "the vehicle's airframe kernel", whole_lines=True)
    _compiled = True
    return took
