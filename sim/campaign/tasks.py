"""One chunk of a campaign, the unit of work a local process or a Dask worker runs: fly its flights
with sim.batch.fly_batch, compute their metrics, and send back the metrics and the full records of
only the chunk's worst flights (the worst K of the campaign are among the chunks' worst K, as
`worst_first` orders every flight the same way wherever it is computed)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from offboard.config.types import Config
from offboard.control.outer_loop import Method
from sim.batch import BATCH_FLIGHTS, BatchRecord, fly_batches
from sim.campaign.metrics import flight_metrics, walls_of
from sim.link_impairment import LinkImpairment


@dataclass
class ChunkTask:
    group: int  # which (gain set, method) of the campaign
    method: Method
    indices: list[int]  # the flights' indices in the envelope
    cfgs: list[Config]
    links: list[LinkImpairment]
    engine: str
    keep_worst: int
    batch: int = BATCH_FLIGHTS  # flights flown at once (sim.batch.fly_batches): the records held at a time


@dataclass
class ChunkResult:
    group: int
    indices: np.ndarray
    metrics: dict[str, np.ndarray]
    reasons: list[str]
    worst: dict[int, np.ndarray]  # flight index -> its record (rows flown, offboard.records.record.COLUMNS)
    wall_s: float
    engine: str


# the order of badness: diverged, then bound violations, then failsafes, then the rest
DIVERGED, VIOLATED, FAILSAFE, FLOWN = range(4)


def worst_first(metrics: dict[str, np.ndarray], indices: np.ndarray) -> np.ndarray:
    """Positions of the flights, worst first: diverged (earliest first), bound violations (deepest
    first), failsafes (earliest first), then by RMS (largest first); ties by flight index."""
    category = np.select(
        [metrics["diverged"], metrics["bound_violation"], metrics["failsafe"]], [DIVERGED, VIOLATED, FAILSAFE], FLOWN
    )
    rms = np.nan_to_num(metrics["rms_m"], nan=np.inf)
    within = np.select(
        [category == DIVERGED, category == VIOLATED, category == FAILSAFE],
        [metrics["ended_at_s"], -metrics["bound_violation_m"], metrics["ended_at_s"]],
        -rms,
    )
    return np.lexsort((indices, within, category))


def fly_chunk(task: ChunkTask, progress: Callable[[int, int], None] | None = None) -> ChunkResult:
    """Fly the chunk a batch at a time (sim.batch.fly_batches), keeping each batch's metrics and,
    of the records, only those of the chunk's worst task.keep_worst flights so far: the memory is
    one batch's records however many flights the chunk has."""
    t0 = time.perf_counter()
    indices = np.asarray(task.indices, dtype=int)
    parts: list[dict[str, np.ndarray]] = []
    reasons: list[str] = []
    engines: set[str] = set()
    worst: dict[int, np.ndarray] = {}
    for a, batch in fly_batches(task.cfgs, task.method, task.links, progress, task.engine, batch=task.batch):
        lower, upper = walls_of(task.cfgs[a : a + len(batch)], batch.column("t"))
        parts.append(flight_metrics(batch, lower, upper))
        reasons += batch.reasons
        engines.add(batch.engine)
        worst = _worst_so_far(parts, indices[: a + len(batch)], worst, batch, a, task.keep_worst)
        del batch  # else it lives on while the next batch is flown: two batches' records at once
    metrics = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    engine = engines.pop() if len(engines) == 1 else "mixed"
    return ChunkResult(task.group, indices, metrics, reasons, worst, time.perf_counter() - t0, engine)


def _worst_so_far(
    parts: list[dict[str, np.ndarray]],
    indices: np.ndarray,
    kept: dict[int, np.ndarray],
    batch: BatchRecord,
    start: int,
    k: int,
) -> dict[int, np.ndarray]:
    """The records of the k worst flights flown so far (worst first): each one either kept from the
    batches before (the worst k of all are among the worst k of any part that holds them) or in
    this batch, whose first flight is flight `start` of the chunk."""
    so_far = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    out: dict[int, np.ndarray] = {}
    for j in worst_first(so_far, indices)[:k]:
        i = int(indices[j])
        if i in kept:
            out[i] = kept[i]
        elif j >= start:
            out[i] = batch.values[j - start, : batch.rows_flown[j - start]].copy()
        else:  # cannot be: a flight of the worst k so far was among the worst k of the flights before
            raise RuntimeError(f"flight {i}: among the worst but its record was not kept")
    return out
