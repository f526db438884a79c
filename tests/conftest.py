import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("MPLBACKEND", "Agg")

PAPER_TOML = ROOT / "configs" / "paper.toml"


@pytest.fixture(scope="session")
def paper_toml() -> Path:
    return PAPER_TOML


# Shared, noisy CI machines: no per-example deadline and no "data generation too slow" health
# check (they judge the machine, not the code). Assertions are unchanged.
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile("ci", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci")


# numba's compiled kernels are cached on disk next to their sources; a fresh clone has none, and a
# cold compile inside a test (a runner or vehicle subprocess readying its kernel mid-test) would
# spend its timeout compiling. The session (the xdist controller, before any worker starts) fills
# the cache once, one subprocess per kernel, side by side; later sessions load it in ~1 s.
_KERNELS = ("offboard.kernel.law", "sim.kernel.airframe", "sim.kernel.batch")


def _has_module(name: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:  # its package is missing
        return False


def pytest_sessionstart(session: pytest.Session) -> None:
    import importlib.util
    import subprocess
    import time

    if hasattr(session.config, "workerinput"):  # an xdist worker: the controller has done it
        return
    if importlib.util.find_spec("numba") is None:
        return
    present = [m for m in _KERNELS if _has_module(m)]
    started = time.perf_counter()
    procs = [
        (m, subprocess.Popen([sys.executable, "-c", f"import {m}; {m}.warm_up(None)"], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
        for m in present
    ]  # fmt: skip
    failed = [(m, p.communicate()[0]) for m, p in procs if p.wait() != 0]
    took = time.perf_counter() - started
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None and took > 2.0:
        reporter.write_line(f"compiled kernels readied in {took:.0f} s (numba's on-disk cache, once per checkout)")
    if failed:
        raise pytest.UsageError("; ".join(f"{m}.warm_up failed: {out.strip()[-500:]}" for m, out in failed))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Real SITL flights one at a time on one xdist worker (every PX4 instance sends its GCS link
    to 14550, and two SITLs halve each other's CPU); everything else is spread over the workers."""
    for item in items:
        if item.get_closest_marker("sitl") is not None:
            item.add_marker(pytest.mark.xdist_group("sitl"))
