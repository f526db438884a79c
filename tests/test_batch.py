"""The batch seam: the reference engine's BatchRecord holds exactly what closed_loop.run recorded."""

import numpy as np

from offboard.config import loading as config
from offboard.control.outer_loop import Method
from sim.batch import fly_batch_reference
from sim.closed_loop import run
from sim.link_impairment import IDEAL_LINK, LinkImpairment


def test_reference_batch_is_the_runs_record():
    cfg = config.load("configs/paper.toml", "best", {"scenario": {"duration_s": 2.0}})
    heavier = cfg.with_plant(mass_kg=cfg.plant.mass_kg * 1.2)
    batch = fly_batch_reference([cfg, heavier], Method.ADAPTIVE)
    assert len(batch) == 2 and batch.engine == "reference"
    for i, c in enumerate((cfg, heavier)):
        arr = run(c, Method.ADAPTIVE).record.array()
        assert batch.rows_flown[i] == len(arr)
        np.testing.assert_array_equal(batch.values[i, : len(arr)], arr)
    assert not batch.diverged.any() and np.isnan(batch.diverged_at_s).all()
    assert not np.array_equal(batch.column("z")[0], batch.column("z")[1])  # the mass mattered


def test_ideal_link():
    assert IDEAL_LINK.is_ideal and not LinkImpairment(setpoint_loss=0.2).is_ideal
