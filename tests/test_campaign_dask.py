"""`offboard campaign --scheduler`: the same campaign on a Dask distributed cluster of this
machine's loopback (a `dask scheduler` and two `dask worker` processes of our own, on free ports,
stopped by PID) gives the same table as the local run."""

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed", reason="Dask distributed is not installed (pip install -e '.[cluster]')")

from distributed import Client

from sim.campaign.keys import parse_vary
from sim.campaign.plan import CampaignSpec
from sim.campaign.report import table_columns
from sim.campaign.run import RunOptions, run_campaign
from sim.campaign.tasks import worst_first

ROOT = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe)] if exe.exists() else [shutil.which("dask") or "dask"]


def _stop(procs: list[subprocess.Popen]) -> None:
    """The workers first (a worker whose scheduler left first keeps trying to reach it), then the
    scheduler; each by its PID, killed if it does not leave within 10 s."""
    for group in (procs[1:], procs[:1]):
        for p in group:
            if p.poll() is None:
                p.terminate()
        for p in group:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)


def _spawn(argv: list[str], log: Path, env: dict) -> subprocess.Popen:
    with open(log, "w") as fh:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=fh, env=env, cwd=log.parent)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """tcp://127.0.0.1:PORT with two single-threaded workers, torn down by PID even on failure."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    tmp = tmp_path_factory.mktemp("dask")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    common = ["--no-dashboard"]
    procs = [_spawn([*_dask(), "scheduler", "--host", "127.0.0.1", "--port", str(port), *common], tmp / "s.log", env)]
    try:
        for i in range(2):
            worker = ["worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny"]
            procs.append(
                _spawn([*_dask(), *worker, "--local-directory", str(tmp / f"w{i}"), *common], tmp / f"w{i}.log", env)
            )
        deadline = time.monotonic() + 60
        with Client(address, timeout=60) as client:
            while len(client.scheduler_info()["workers"]) < 2:
                assert all(p.poll() is None for p in procs), "a dask process exited; see its log"
                assert time.monotonic() < deadline, "the workers did not join"
                time.sleep(0.1)
        yield address
    finally:
        _stop(procs)


def _spec() -> CampaignSpec:
    varies = (
        "plant.mass_kg=scale:0.7:1.3",
        "scenario.initial_position_m[0]=uniform:-0.5:0.5",
        "link.telemetry_latency_s=uniform:0:0.03",
    )
    return CampaignSpec(
        str(ROOT / "configs" / "paper.toml"),
        "best",
        6,
        11,
        tuple(parse_vary(v) for v in varies),
        {"scenario": {"duration_s": 2.0}},
        {"setpoint_loss": 0.2},
    )


def _table(result):
    return {k: [("nan" if isinstance(x, float) and x != x else x) for x in v] for k, v in table_columns(result).items()}


def test_the_dask_run_equals_the_local_run(cluster):
    local = run_campaign(_spec(), RunOptions(workers=1, keep_worst=2))
    remote = run_campaign(_spec(), RunOptions(workers=2, scheduler=cluster, chunk_size=2, keep_worst=2))
    assert remote.ran_on.startswith(f"Dask at {cluster} (2 workers)")
    assert _table(remote) == _table(local)
    top = worst_first(local.groups[0].metrics, np.arange(6))[:2]
    for j in top:  # the worst flights' records came back from the workers bit for bit
        np.testing.assert_array_equal(remote.groups[0].worst[int(j)], local.groups[0].worst[int(j)])
