"""A whole campaign: plan the flights (validated), cut them into chunks, run the chunks where
asked (executor.py) and put the results back in flight order."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from offboard.config.types import Config
from offboard.control.outer_loop import Method
from sim.batch import BATCH_FLIGHTS
from sim.campaign import executor
from sim.campaign.keys import Vary, check_unique
from sim.campaign.metrics import COLUMNS
from sim.campaign.plan import CampaignSpec, Flight, build_flights, check_sizes, load_gain_set
from sim.campaign.sweep import GainSet, gain_sets
from sim.campaign.tasks import ChunkResult, ChunkTask

CHUNKS_PER_WORKER = 4  # enough chunks to balance uneven flights (divergences end early), few enough to stay cheap


@dataclass(frozen=True)
class RunOptions:
    workers: int = 1  # local processes (1: in this process)
    scheduler: str | None = None  # a Dask scheduler's address: run there instead
    chunk_size: int | None = None  # flights per task (default: CHUNKS_PER_WORKER chunks per worker)
    keep_worst: int = 5
    sweeps: tuple[Vary, ...] = ()
    sweep_n: int = 8
    batch: int = BATCH_FLIGHTS  # flights a task flies at once (sim.batch.fly_batches): its records held at a time


@dataclass
class Group:
    """The flights of one gain set flown with one method, in flight order."""

    index: int
    gain_set: GainSet
    method: Method
    flights: list[Flight]
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    reasons: list[str] = field(default_factory=list)
    worst: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass
class CampaignResult:
    spec: CampaignSpec
    base: Config
    groups: list[Group]
    ran_on: str
    engine: str
    timing_s: dict[str, float]
    sweeps: tuple[Vary, ...] = ()


def plan(spec: CampaignSpec, opts: RunOptions) -> tuple[Config, list[Group]]:
    """Every flight of every (gain set, method), built and validated before anything flies."""
    check_unique([*spec.varies, *opts.sweeps])
    base = load_gain_set(spec, {})
    sets = gain_sets(list(opts.sweeps), base, opts.sweep_n, spec.seed)
    check_sizes(spec.n, len(sets), len(spec.methods))
    groups: list[Group] = []
    for gs in sets:
        flights = build_flights(spec, gs.index, gs.overrides, gs.link)
        for method in spec.methods:
            groups.append(Group(len(groups), gs, method, flights))
    return base, groups


def chunk_size(n_flights: int, opts: RunOptions, n_groups: int) -> int:
    if opts.chunk_size is not None:
        return max(1, opts.chunk_size)
    workers = max(1, opts.workers)
    return max(1, math.ceil(n_flights * n_groups / (workers * CHUNKS_PER_WORKER)))


def tasks_of(groups: list[Group], spec: CampaignSpec, opts: RunOptions) -> list[ChunkTask]:
    size = chunk_size(spec.n, opts, len(groups))
    out = []
    for g in groups:
        for a in range(0, len(g.flights), size):
            part = g.flights[a : a + size]
            out.append(
                ChunkTask(
                    g.index,
                    g.method,
                    [f.index for f in part],
                    [f.cfg for f in part],
                    [f.link for f in part],
                    spec.engine,
                    min(opts.keep_worst, len(part)),
                    opts.batch,
                )
            )
    return out


def _collect(groups: list[Group], results: list[ChunkResult]) -> None:
    """The chunks' results into their groups, in flight order."""
    for g in groups:
        mine = sorted((r for r in results if r.group == g.index), key=lambda r: int(r.indices[0]))
        idx = np.concatenate([r.indices for r in mine])
        if not np.array_equal(idx, np.arange(len(g.flights))):
            raise RuntimeError(
                f"group {g.index}: the chunks returned flights {idx[:5]}..., not 0..{len(g.flights) - 1}"
            )
        g.metrics = {k: np.concatenate([r.metrics[k] for r in mine]) for k in COLUMNS}
        g.reasons = [why for r in mine for why in r.reasons]
        for r in mine:
            g.worst.update(r.worst)


def run_campaign(
    spec: CampaignSpec, opts: RunOptions, progress: Callable[[int, int], None] | None = None
) -> CampaignResult:
    """Plan, fly and collect; progress(flights done, flights in all)."""
    t0 = time.perf_counter()
    base, groups = plan(spec, opts)
    tasks = tasks_of(groups, spec, opts)
    total = sum(len(t.indices) for t in tasks)
    t1 = time.perf_counter()
    results: list[ChunkResult] = []
    done = [0]
    engines: set[str] = set()

    def on_result(r: ChunkResult) -> None:
        results.append(r)
        engines.add(r.engine)
        done[0] += len(r.indices)
        if progress is not None:
            progress(done[0], total)

    if opts.scheduler:
        where = executor.run_dask(tasks, opts.scheduler, on_result)
    elif opts.workers <= 1 or len(tasks) == 1:

        def on_flight(k: int, n: int) -> None:  # within a chunk flown here: per flight
            if progress is not None and k < n:
                progress(done[0] + k, total)

        where = executor.run_in_process(tasks, on_result, on_flight)
    else:
        where = executor.run_local(tasks, opts.workers, on_result)
    t2 = time.perf_counter()
    _collect(groups, results)
    timing = {"plan_s": t1 - t0, "fly_s": t2 - t1, "flights": float(total)}
    return CampaignResult(spec, base, groups, where, "+".join(sorted(engines)) or spec.engine, timing, opts.sweeps)
