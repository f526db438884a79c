"""Where a campaign's chunks run: in this process (--workers 1), on the local cores (a process
pool, the default) or on a Dask distributed cluster (--scheduler tcp://HOST:PORT). Each way runs
the same tasks.fly_chunk on the same chunks and streams each result back as it completes, so the
campaign's table does not depend on where it ran."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence

from sim.campaign.tasks import ChunkResult, ChunkTask, fly_chunk
from sim.parent_death import pool_initargs, pool_initializer

OnResult = Callable[[ChunkResult], None]


class ClusterError(RuntimeError):
    """The Dask cluster cannot be used (not installed, unreachable); the message says which."""


def run_in_process(tasks: Sequence[ChunkTask], on_result: OnResult, on_flight=None) -> str:
    for task in tasks:
        on_result(fly_chunk(task, on_flight))
    return "one process (this one)"


def run_local(tasks: Sequence[ChunkTask], workers: int, on_result: OnResult) -> str:
    """A pool of `workers` fresh processes (spawned: no state inherited from this one), results as
    they complete; an interrupt or a failure terminates the workers instead of waiting for them, and
    they die with this process however it dies (sim.parent_death). No more processes than tasks (a
    worker with nothing to do is a process started for nothing)."""
    workers = max(1, min(workers, len(tasks)))
    ctx = multiprocessing.get_context("spawn")
    pool = ctx.Pool(processes=workers, initializer=pool_initializer, initargs=pool_initargs())
    try:
        for result in pool.imap_unordered(fly_chunk, tasks, chunksize=1):
            on_result(result)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return f"{workers} local processes"


def run_dask(tasks: Sequence[ChunkTask], scheduler: str, on_result: OnResult, timeout_s: float = 30.0) -> str:
    """Each chunk a task on the cluster at `scheduler`; results as they complete. The workers need
    this package installed (the same version: they unpickle its Configs and run its loop)."""
    try:
        from distributed import Client, KilledWorker
        from distributed import as_completed as dask_as_completed
    except ImportError:
        raise ClusterError("--scheduler needs Dask: pip install 'offboard[cluster]'") from None
    try:
        client = Client(scheduler, timeout=timeout_s)
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    with client:
        n_workers = len(client.scheduler_info().get("workers", {}))
        if n_workers == 0:
            raise ClusterError(f"--scheduler {scheduler}: the cluster has no workers")
        futures = [client.submit(fly_chunk, t, pure=False) for t in tasks]
        try:
            for fut in dask_as_completed(futures):
                on_result(fut.result())
        except ImportError as exc:  # a worker without this package (or another version of it)
            raise ClusterError(
                f"a worker cannot run the campaign ({exc}): install this package on every worker"
            ) from None
        except KilledWorker as exc:
            raise ClusterError(f"the cluster lost the workers running a chunk ({exc})") from None
        finally:
            client.cancel(futures)
    return f"Dask at {scheduler} ({n_workers} workers)"
