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
