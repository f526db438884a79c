"""Table 2 metrics on records whose answers are known."""

import math

import numpy as np
import pytest

from offboard.control.barrier import PositionBounds
from offboard.records.metrics import table2
from offboard.records.record import COLUMNS, Record

BOUNDS = PositionBounds((-2.2,) * 3, (2.2,) * 3)


def synthetic(fn, seconds=50.0, dt=0.01):
    rec = Record(COLUMNS)
    idx = {c: i for i, c in enumerate(COLUMNS)}
    for k in range(int(round(seconds / dt)) + 1):
        t = k * dt
        row = [0.0] * len(COLUMNS)
        row[idx["t"]] = t
        for name, value in fn(t).items():
            row[idx[name]] = value
        rec.append(tuple(row))
    return rec


def test_signed_max_settling_and_rms():
    def fn(t):
        e = 1.5 * math.exp(-3 * t) + (0.002 * math.sin(t) - 0.003 if t > 40 else 0.0)
        return {"y": 1.5 - e, "y_d": 1.5, "psi": 0.1 + (0.0004 if t > 45 else 0.0), "psi_d": 0.1}

    m = table2(synthetic(fn), BOUNDS)
    assert m["steady_state_error_m"][1] == pytest.approx(0.003 - 0.002 * math.sin(4 * math.pi / 3 * 1.5), abs=2e-3)
    assert m["steady_state_error_m"][1] > 0  # signed: actual - desired
    assert m["steady_state_yaw_error_rad"] == pytest.approx(0.0004)
    # ||e|| = 1.5 exp(-3t) < 0.075 after t = ln(20)/3
    assert m["settling_time_s"] == pytest.approx(math.log(20) / 3, abs=0.011)
    assert not m["bound_violation"]


def test_yaw_error_wraps():
    m = table2(synthetic(lambda t: {"psi": math.pi - 0.001, "psi_d": -math.pi + 0.001}), BOUNDS)
    assert m["steady_state_yaw_error_rad"] == pytest.approx(-0.002)


def test_violation_and_never_settling():
    m = table2(synthetic(lambda t: {"x": 2.3 if 10 < t < 11 else 0.0, "x_d": 0.0, "z": 0.0, "z_d": 0.1}), BOUNDS)
    assert m["bound_violation"] and m["bound_violation_m"] == pytest.approx(0.1)
    assert m["max_abs_position_m"][0] == pytest.approx(2.3)
    assert m["settling_time_s"] is None


def test_diverged_run_has_no_steady_state():
    m = table2(synthetic(lambda t: {"x": 2.25, "x_d": 0.0}, seconds=3.0), BOUNDS, diverged=True)
    assert m["steady_state_error_m"] == [None, None, None] and m["settling_time_s"] is None
    assert m["bound_violation"]


def test_csv_round_trip(tmp_path):
    rec = synthetic(lambda t: {"x": t}, seconds=0.1)
    rec.write_csv(tmp_path / "r.csv")
    back = Record.read_csv(tmp_path / "r.csv")
    assert back.columns == COLUMNS
    assert np.allclose(back.column("x"), rec.column("x"))
