"""One chunk of a campaign, the unit of work a local process or a Dask worker runs: fly its flights
with sim.batch.fly_batch, compute their metrics, and send back the metrics and the full records of
only the chunk's worst flights (the worst K of the campaign are among the chunks' worst K, as
`worst_first` orders every flight the same way wherever it is computed)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from offboard.config import Config
from offboard.control.outer_loop import Method
from sim.batch import fly_batch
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


@dataclass
class ChunkResult:
    group: int
    indices: np.ndarray
    metrics: dict[str, np.ndarray]
    reasons: list[str]
    worst: dict[int, np.ndarray]  # flight index -> its record (rows flown, offboard.record.COLUMNS)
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
    t0 = time.perf_counter()
    batch = fly_batch(task.cfgs, task.method, task.links, progress=progress, engine=task.engine)
    lower, upper = walls_of(task.cfgs, batch.column("t"))
    metrics = flight_metrics(batch, lower, upper)
    indices = np.asarray(task.indices, dtype=int)
    keep = worst_first(metrics, indices)[: task.keep_worst]
    worst = {int(indices[j]): batch.values[j, : batch.rows_flown[j]].copy() for j in keep}
    return ChunkResult(task.group, indices, metrics, list(batch.reasons), worst, time.perf_counter() - t0, batch.engine)
