"""Flying a batch with the compiled kernel: pack the configs, run the prange driver a chunk at a
time (the link's draws are per tick, so a chunk bounds their memory), and word each early end as
sim.closed_loop does."""

from __future__ import annotations

import math
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from offboard.config.types import Config
from offboard.control.barrier import OutOfBoundsError
from offboard.control.outer_loop import Method
from offboard.kernel.law import available
from offboard.records.record import COLUMNS
from sim.kernel import layout as L
from sim.kernel.cache import drop_stale_cache as _drop_stale_cache
from sim.kernel.pack import delay_periods, link_draws, n_rows, pack, pack_inner_loop, unsupported_reason
from sim.link_impairment import LinkImpairment

CHUNK = 256  # flights per call of the compiled driver


@dataclass
class KernelFlights:
    """sim.batch.BatchRecord's fields (its columns are offboard.records.record.COLUMNS)."""

    values: np.ndarray
    rows_flown: np.ndarray
    diverged: np.ndarray
    diverged_at_s: np.ndarray
    reasons: list[str]
    failsafe: np.ndarray


class KernelUnavailableError(RuntimeError):
    """numba is not importable, so the kernel cannot run."""


def _driver():
    ok, why = available()
    if not ok:
        raise KernelUnavailableError(why)
    from sim.kernel.driver import fly_many

    return fly_many


_LAUNCH = threading.Lock()  # one parallel batch at a time per process (it takes every core; and
# numba's workqueue threading layer, used where neither OpenMP nor TBB is, aborts on concurrent launches)


def _fly(P, init, draws, out, detail, results) -> None:
    """The batch in parallel, or one flight on this thread (no thread pool to wake for it)."""
    if len(P) != 1:
        fly_many = _driver()
        with _LAUNCH:
            fly_many(P, init, draws, out, detail, results)
        return
    from sim.kernel.flight import fly_one

    results[0] = fly_one(P[0], init[0][0], init[1][0], tuple(d[0] for d in draws), out[0], detail[0])


def _arrays(n: int, rows: int, ticks: int, delay: int) -> tuple:
    """The driver's inputs for n flights, in the one layout (dtypes, C order) it is compiled for."""
    P = np.zeros((n, L.SIZE))
    init = (np.zeros((n, 5, 3)), np.zeros((n, 4, max(delay, 1), 2)))
    draws = (np.zeros((n, ticks)), np.zeros((n, ticks), dtype=np.bool_), np.zeros((n, ticks)),
             np.zeros((n, ticks), dtype=np.bool_))  # fmt: skip
    results = np.zeros((n, 3))
    return P, init, draws, np.full((n, rows, len(COLUMNS)), math.nan), np.zeros((n, L.DETAIL_SIZE)), results


_compiled = False


def warm_up(stream: TextIO | None = sys.stderr) -> float | None:
    """Compile the kernel (or load it from numba's on-disk cache) once per process. Writes one line
    to `stream` when it compiles ("compiling the kernel (once; cached on disk) ... 7.1 s") and
    nothing when the cache serves it; returns the compile time in s, or None."""
    global _compiled
    fly_many = _driver()
    if _compiled:
        return None
    _drop_stale_cache(fly_many)
    from offboard.kernel.cache import timed_compile

    def exercise() -> None:
        for n in (1, 2):  # one flight alone, and the parallel batch
            _fly(*_arrays(n, 1, 1, 0))  # N_STEPS 0, everything zero: each ends at once

    took = timed_compile(exercise, stream, "the kernel")
    _compiled = True
    return took


def fly_batch_kernel(
    cfgs: Sequence[Config],
    method: Method,
    impairments: Sequence[LinkImpairment] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> KernelFlights:
    """What sim.batch.fly_batch_reference records, flown by the kernel (sim.batch wraps it in a
    BatchRecord). Every config must be supported (unsupported_reason None), else ValueError."""
    if impairments is not None and len(impairments) != len(cfgs):
        raise ValueError(f"{len(impairments)} impairments for {len(cfgs)} configs")
    for cfg in cfgs:
        reason = unsupported_reason(cfg, method)
        if reason:
            raise ValueError(f"the kernel cannot fly this config: {reason}")
    warm_up()
    n = len(cfgs)
    rows = max((n_rows(c) for c in cfgs), default=0)
    values = _uninitialised((n, rows, len(COLUMNS)))  # the kernel writes every value
    results, details = np.zeros((n, 3)), np.zeros((n, L.DETAIL_SIZE))
    for i0 in range(0, n, CHUNK):
        part = list(range(i0, min(n, i0 + CHUNK)))
        imps = [None if impairments is None else impairments[i] for i in part]
        P, init, draws = _pack_chunk([cfgs[i] for i in part], method, imps)
        i1 = i0 + len(part)
        _fly(P, init, draws, values[i0:i1], details[i0:i1], results[i0:i1])
        if progress is not None:
            progress(i0 + len(part), n)
    codes = results[:, 1].astype(int)
    failsafe = np.isin(codes, (L.END_STALE_TELEMETRY, L.END_SETPOINT_TIMEOUT, L.END_WORST_AGE))
    diverged = (codes != L.END_NONE) & ~failsafe
    reasons = [end_reason(int(codes[i]), details[i], cfgs[i]) for i in range(n)]
    at = np.where(codes != L.END_NONE, results[:, 2], math.nan)
    return KernelFlights(values, results[:, 0].astype(int), diverged, at, reasons, failsafe)


def _uninitialised(shape: tuple[int, ...]) -> np.ndarray:
    """np.empty without numpy's transparent-huge-page hint: on this VM the first touch of a
    freshly mapped GB with huge pages took 3.5 to 5.5 s (compaction), without them 0.6 s."""
    try:
        from numpy._core import multiarray
    except ImportError:  # numpy < 2
        return np.empty(shape)
    hint = getattr(multiarray, "_set_madvise_hugepage", None)
    if hint is None:
        return np.empty(shape)
    previous = hint(False)
    try:
        return np.empty(shape)
    finally:
        hint(previous)


def _pack_chunk(cfgs: list[Config], method: Method, imps: list[LinkImpairment | None]) -> tuple:
    ticks = max(n_rows(c) for c in cfgs)
    delay = max(delay_periods(c) for c in cfgs)
    P, init, draws, _, _, _ = _arrays(len(cfgs), 0, ticks, delay)
    for j, (cfg, imp) in enumerate(zip(cfgs, imps)):
        P[j] = pack(cfg, method, imp)
        pack_inner_loop(P[j], cfg, init[0][j], init[1][j])
        if P[j, L.IMPAIRED]:
            for a, d in zip(draws, link_draws(imp, 1.0 / cfg.rates.outer_hz, n_rows(cfg))):  # type: ignore[arg-type]
                a[j, : len(d)] = d
    return P, init, draws


_LAW_FAILURE = "numerical failure in the law ({})"
_FIXED_REASONS = {
    L.END_NONE: "",
    L.END_NON_FINITE: "non-finite state",
    L.END_LOST: "position a whole bounds width outside the bounds",
    L.END_NORMALIZE: _LAW_FAILURE.format("ValueError: cannot normalize a zero or non-finite vector"),
    L.END_OVERFLOW: _LAW_FAILURE.format("OverflowError: (34, 'Numerical result out of range')"),
}


def end_reason(code: int, detail: np.ndarray, cfg: Config) -> str:
    """sim.closed_loop's words for how a flight ended ("" if it flew its duration)."""
    if code in _FIXED_REASONS:
        return _FIXED_REASONS[code]
    if code == L.END_OUT_OF_BOUNDS:
        axis = int(detail[0])
        a = cfg.bounds.axes()[axis]
        return f"state outside the bounds' domain ({OutOfBoundsError(axis, float(detail[1]), a.lower, a.upper)})"
    if code == L.END_NON_FINITE_COMMAND:
        force = (float(detail[0]), float(detail[1]), float(detail[2]))
        return f"outer loop produced a non-finite command from force {force}"
    if code == L.END_STALE_TELEMETRY:
        return f"failsafe: telemetry {float(detail[0]) * 1e3:.0f} ms old (the runner holds)"
    if code == L.END_WORST_AGE:
        worst = cfg.latency.worst_age_s if cfg.latency is not None else math.inf
        return (
            f"failsafe: telemetry {float(detail[0]) * 1e3:.0f} ms old, beyond latency.worst_age_s "
            f"{worst * 1e3:.0f} ms (the runner holds)"
        )
    if code == L.END_SETPOINT_TIMEOUT:
        return f"failsafe: no setpoint for {float(detail[0]) * 1e3:.0f} ms (the autopilot's offboard loss)"
    raise AssertionError(f"unknown end code {code}")
