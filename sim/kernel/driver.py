"""The compiled batch: a prange loop over vehicles, each flying kernel.flight.fly_one."""

from __future__ import annotations

from numba import prange

from sim.kernel.flight import fly_one
from sim.kernel.jit import batch_kernel


@batch_kernel
def fly_many(P, init, draws, out, detail, results) -> None:
    """Fly P.shape[0] flights in parallel. init = (channels (n, 5, 3), delay lines (n, 4, d, 2));
    draws = the link's (telemetry arrival, lost, setpoint arrival, lost), (n, ticks) each;
    out (n, rows, columns), every value written; detail (n, DETAIL_SIZE); results = (rows flown and end
    code and end time s, (n, 3) float64)."""
    ms, line = init
    tel_arrival, tel_lost, sp_arrival, sp_lost = draws
    for i in prange(P.shape[0]):
        rows, code, t = fly_one(
            P[i], ms[i], line[i], (tel_arrival[i], tel_lost[i], sp_arrival[i], sp_lost[i]), out[i], detail[i]
        )
        results[i, 0] = rows
        results[i, 1] = code
        results[i, 2] = t
