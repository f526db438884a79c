"""A batch of in-process flights: many configs, one method, one array of records.

This is the seam between the closed loop (`sim.closed_loop.run`, the readable reference, and the
compiled kernel that reproduces it) and the studies built on many flights (`offboard campaign`):
a study builds a list of Configs, says how the link between the outer and the inner loop is
impaired, and gets one BatchRecord back, whichever engine flew it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from offboard.config.types import Config
from offboard.control.outer_loop import Method
from offboard.records.record import COLUMNS
from sim.closed_loop import run
from sim.engines import ENGINES
from sim.link_impairment import LinkImpairment


@dataclass
class BatchRecord:
    """The records of n flights on one time grid (the outer period): values[i, k, j] is column j
    (offboard.records.record.COLUMNS) of flight i at row k; rows after a flight ended are NaN.
    rows_flown[i] counts the rows flight i has (its last one is the state that ended it when it
    diverged, as in sim.closed_loop)."""

    columns: tuple[str, ...]
    values: np.ndarray  # (n_flights, n_rows, n_columns), float64
    rows_flown: np.ndarray  # (n_flights,), int
    diverged: np.ndarray  # (n_flights,), bool
    diverged_at_s: np.ndarray  # (n_flights,), float: when it ended early (diverged or failsafe), else NaN
    reasons: list[str] = field(default_factory=list)  # why each flight ended early ("" if it did not)
    failsafe: np.ndarray | None = None  # (n_flights,), bool: ended by a link failsafe (LinkImpairment)
    engine: str = "reference"  # which engine flew it: "reference", "kernel" or "mixed" (some of each)

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def column(self, name: str) -> np.ndarray:
        """(n_flights, n_rows) of one column."""
        return self.values[:, :, self.columns.index(name)]


Progress = Callable[[int, int], None]  # (flights done, flights in all)


def fly_batch_reference(
    cfgs: Sequence[Config],
    method: Method,
    impairments: Sequence[LinkImpairment] | None = None,
    progress: Progress | None = None,
) -> BatchRecord:
    """Fly each config with the readable reference loop, one after another (slow, exact)."""
    if impairments is not None and len(impairments) != len(cfgs):
        raise ValueError(f"{len(impairments)} impairments for {len(cfgs)} configs")
    n_rows = max((int(round(c.duration_s * c.rates.outer_hz)) + 1 for c in cfgs), default=0)
    values = np.full((len(cfgs), n_rows, len(COLUMNS)), np.nan)
    rows = np.zeros(len(cfgs), dtype=int)
    diverged = np.zeros(len(cfgs), dtype=bool)
    at = np.full(len(cfgs), np.nan)
    failsafe = np.zeros(len(cfgs), dtype=bool)
    reasons = []
    for i, cfg in enumerate(cfgs):
        result = run(cfg, method, impairment=None if impairments is None else impairments[i])
        arr = result.record.array()
        values[i, : len(arr)] = arr
        rows[i] = len(arr)
        diverged[i], failsafe[i] = result.diverged, result.failsafe
        at[i] = _nan_if_none(result.diverged_at_s)
        reasons.append(result.divergence_reason)
        if progress is not None:
            progress(i + 1, len(cfgs))
    return BatchRecord(COLUMNS, values, rows, diverged, at, reasons, failsafe)


def _nan_if_none(v: float | None) -> float:
    return float("nan") if v is None else float(v)


def _stderr_line(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def fly_batch(
    cfgs: Sequence[Config],
    method: Method,
    impairments: Sequence[LinkImpairment] | None = None,
    progress: Progress | None = None,
    engine: str = "reference",
    *,
    notice: Callable[[str], None] | None = _stderr_line,
) -> BatchRecord:
    """Fly a batch with the named engine (ENGINES). "kernel" flies every flight compiled (an
    unsupported flight, or numba missing, is an error: sim.kernel.KernelUnavailableError or
    ValueError); "auto" flies compiled what sim.kernel.unsupported_reason accepts and the rest
    with the reference, saying so in one line per reason through `notice` (BatchRecord.engine:
    "kernel", "reference" or "mixed")."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}: one of {', '.join(ENGINES)}")
    if impairments is not None and len(impairments) != len(cfgs):
        raise ValueError(f"{len(impairments)} impairments for {len(cfgs)} configs")
    if engine == "reference":
        return fly_batch_reference(cfgs, method, impairments, progress)
    from sim import kernel

    if engine == "kernel":
        return _fly_kernel(cfgs, method, impairments, progress)
    ok, why = kernel.available()
    if not ok:
        if notice is not None:
            notice(f"{why}: flying the reference loop (slow; pip install numba for the compiled kernel)")
        return fly_batch_reference(cfgs, method, impairments, progress)
    return _fly_auto(cfgs, method, impairments, progress, notice)


BATCH_FLIGHTS = 256  # flights per batch of fly_batches (the kernel's prange chunk): ~0.3 GB of 50 s records


def fly_batches(
    cfgs: Sequence[Config],
    method: Method,
    impairments: Sequence[LinkImpairment] | None = None,
    progress: Progress | None = None,
    engine: str = "reference",
    *,
    batch: int = BATCH_FLIGHTS,
    notice: Callable[[str], None] | None = _stderr_line,
) -> Iterator[tuple[int, BatchRecord]]:
    """fly_batch over consecutive slices of at most `batch` flights, each yielded as it is flown as
    (the index of its first flight in cfgs, its BatchRecord): a caller that keeps what it needs of
    each (a campaign: the metrics and its worst flights) holds one slice's records at a time, not
    all of them. The same flights as fly_batch(cfgs, ...) (each flight is flown on its own);
    progress counts over all of cfgs, and each notice line is said once. No cfgs: one empty batch."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}: one of {', '.join(ENGINES)}")
    if impairments is not None and len(impairments) != len(cfgs):
        raise ValueError(f"{len(impairments)} impairments for {len(cfgs)} configs")
    if batch < 1:
        raise ValueError(f"batch {batch}: at least 1 flight")
    said: set[str] = set()

    def once(text: str) -> None:
        if notice is not None and text not in said:
            said.add(text)
            notice(text)

    for a in range(0, max(len(cfgs), 1), batch):
        b = min(len(cfgs), a + batch)

        def part(k: int, _: int, a: int = a) -> None:
            if progress is not None:
                progress(a + k, len(cfgs))

        imps = None if impairments is None else impairments[a:b]
        yield a, fly_batch(cfgs[a:b], method, imps, part, engine, notice=once)


def _fly_auto(cfgs, method, impairments, progress, notice) -> BatchRecord:
    from sim import kernel

    reasons = [kernel.unsupported_reason(c, method) for c in cfgs]
    fast = [i for i, r in enumerate(reasons) if r is None]
    slow = [i for i, r in enumerate(reasons) if r is not None]
    if notice is not None:
        for reason in dict.fromkeys(r for r in reasons if r is not None):
            count = sum(r == reason for r in reasons)
            notice(f"{count} flight{'s' * (count != 1)} by the reference loop: {reason}")
    if not slow:
        return _fly_kernel(cfgs, method, impairments, progress)
    if not fast:
        return fly_batch_reference(cfgs, method, impairments, progress)

    def imps(idx):
        return None if impairments is None else [impairments[i] for i in idx]

    done = [0, 0]

    def part_progress(j: int):
        def report(n_done: int, _: int) -> None:
            done[j] = n_done
            if progress is not None:
                progress(done[0] + done[1], len(cfgs))

        return report

    a = _fly_kernel([cfgs[i] for i in fast], method, imps(fast), part_progress(0))
    b = fly_batch_reference([cfgs[i] for i in slow], method, imps(slow), part_progress(1))
    return _merge(len(cfgs), (fast, a), (slow, b))


def _fly_kernel(cfgs, method, impairments=None, progress=None) -> BatchRecord:
    from sim import kernel

    k = kernel.fly_batch_kernel(cfgs, method, impairments, progress)
    return BatchRecord(COLUMNS, k.values, k.rows_flown, k.diverged, k.diverged_at_s, k.reasons, k.failsafe, "kernel")


def _merge(n: int, *parts: tuple[list[int], BatchRecord]) -> BatchRecord:
    """One BatchRecord of flights flown in parts (indices into the whole, the part's record)."""
    n_rows = max(p.values.shape[1] for _, p in parts)
    values = np.full((n, n_rows, len(COLUMNS)), np.nan)
    rows, diverged = np.zeros(n, dtype=int), np.zeros(n, dtype=bool)
    at, failsafe, reasons = np.full(n, np.nan), np.zeros(n, dtype=bool), [""] * n
    for idx, p in parts:
        values[idx, : p.values.shape[1]] = p.values
        rows[idx], diverged[idx], at[idx] = p.rows_flown, p.diverged, p.diverged_at_s
        failsafe[idx] = p.failsafe if p.failsafe is not None else False
        for j, i in enumerate(idx):
            reasons[i] = p.reasons[j]
    return BatchRecord(COLUMNS, values, rows, diverged, at, reasons, failsafe, engine="mixed")
