"""Closed-loop flights of the paper's scenario in-process, with numeric thresholds.

Each 50 s flight takes about a second. The thresholds are the issue's targets (the paper's
Table 2 figures for Method 1, and a tenth / a fifth of them), not loosened to pass.
"""

import pytest

from offboard.config import loading as config
from offboard.control.outer_loop import Method
from offboard.records.metrics import table2
from sim.closed_loop import run

PAPER_M1_SSE_M = (0.011, 0.037, 0.023)
PAPER_M1_YAW_RAD = 0.00079


def fly(preset, method=Method.ADAPTIVE, **plant_changes):
    cfg = config.load(preset=preset)
    if plant_changes:
        cfg = cfg.with_plant(**plant_changes)
    res = run(cfg, method)
    return res, table2(res.record, cfg.bounds, res.diverged)


def assert_within(m, sse_limit, yaw_limit):
    assert not m["bound_violation"]
    for i in range(3):
        assert abs(m["steady_state_error_m"][i]) <= sse_limit[i], ("xyz"[i], m["steady_state_error_m"])
    assert abs(m["steady_state_yaw_error_rad"]) <= yaw_limit


def test_paper_gains_with_the_printed_100hz_inner_loop_diverge_at_once():
    res, m = fly("paper")
    assert res.diverged and res.diverged_at_s < 1.0


def test_paper_gains_at_1khz_lose_the_bounds_because_the_attitude_loop_is_too_slow():
    res, m = fly("paper-1khz")
    assert res.diverged and "outside the bounds' domain" in res.divergence_reason
    assert m["bound_violation"]


def test_retuned_preset_meets_every_table2_figure_of_method1():
    res, m = fly("retuned")
    assert not res.diverged
    assert_within(m, PAPER_M1_SSE_M, PAPER_M1_YAW_RAD)
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 1.86


def test_best_preset_meets_a_tenth_of_the_paper_and_settles_within_a_second():
    res, m = fly("best")
    assert not res.diverged
    assert_within(m, [v / 10 for v in PAPER_M1_SSE_M], PAPER_M1_YAW_RAD / 10)
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 1.0


def test_best_preset_with_a_heavier_vehicle():
    res, m = fly("best", mass_kg=2.4)
    assert not res.diverged
    assert_within(m, [v / 5 for v in PAPER_M1_SSE_M], PAPER_M1_YAW_RAD / 5)


def test_best_preset_with_tripled_disturbances():
    cfg = config.load(preset="best")
    res, m = fly(
        "best",
        force_disturbance_n=cfg.plant.force_disturbance_n.scaled(3),
        torque_disturbance_n_m=cfg.plant.torque_disturbance_n_m.scaled(3),
    )
    assert not res.diverged
    assert_within(m, [v / 5 for v in PAPER_M1_SSE_M], PAPER_M1_YAW_RAD / 5)


def test_adaptive_part_is_worth_something_in_best_against_method2():
    _, m1 = fly("best", Method.ADAPTIVE)
    _, m2 = fly("best", Method.NON_ADAPTIVE)
    # the 0.25 g mass mismatch leaves centimetres in z without the estimate, micrometres with it
    assert abs(m2["steady_state_error_m"][2]) > 0.01
    assert abs(m1["steady_state_error_m"][2]) < abs(m2["steady_state_error_m"][2]) / 100


def test_record_has_the_columns_and_one_row_per_outer_period():
    res, _ = fly("retuned")
    assert len(res.record) == 5001
    for name in (
        "t",
        "x",
        "y",
        "z",
        "x_d",
        "y_d",
        "z_d",
        "psi",
        "psi_d",
        "U1",
        "U2",
        "U3",
        "U4",
        "eta_p_x",
        "d_hat_p_z",
        "eta_a_x",
        "tau_hat_z",
    ):
        assert res.record.has(name)
    assert res.record.column("t")[-1] == pytest.approx(50.0)
