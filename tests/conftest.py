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
