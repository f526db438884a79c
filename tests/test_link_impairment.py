"""The in-process link between the outer law and the vehicle (sim.link_impairment), in the
reference loop: what each impairment does, and that it is reproducible from its seed."""

import numpy as np
import pytest

from offboard.config import loading as config
from offboard.control.outer_loop import Method
from offboard.records.metrics import table2
from sim.closed_loop import run
from sim.link_impairment import ImpairedLink, LinkImpairment, arrival_times_s


@pytest.fixture(scope="module")
def cfg():
    return config.load("configs/paper.toml", "best", {"scenario": {"duration_s": 12.0}})


@pytest.fixture(scope="module")
def ideal(cfg):
    return run(cfg, Method.ADAPTIVE)


def test_an_impaired_path_that_impairs_nothing_flies_the_ideal_loop_bit_for_bit(cfg, ideal):
    never = LinkImpairment(setpoint_loss=1e-300)  # not ideal, so it takes the impaired path
    assert not never.is_ideal
    np.testing.assert_array_equal(run(cfg, Method.ADAPTIVE, impairment=never).record.array(), ideal.record.array())


def test_latency_costs_tracking_and_is_reproducible(cfg, ideal):
    imp = LinkImpairment(
        telemetry_latency_s=0.01, telemetry_jitter_s=0.01, setpoint_latency_s=0.005, setpoint_loss=0.2, seed=7
    )
    a, b = run(cfg, Method.ADAPTIVE, impairment=imp), run(cfg, Method.ADAPTIVE, impairment=imp)
    np.testing.assert_array_equal(a.record.array(), b.record.array())
    other = run(cfg, Method.ADAPTIVE, impairment=LinkImpairment(**{**imp.__dict__, "seed": 8}))
    assert not np.array_equal(a.record.array(), other.record.array())
    assert not (a.diverged or a.failsafe), a.divergence_reason
    rms_ideal = table2(ideal.record, cfg.bounds)["rms_position_error_m"]
    rms = table2(a.record, cfg.bounds)["rms_position_error_m"]
    assert rms > 3 * rms_ideal  # 15 to 25 ms of delay is not free for the stiff `best` gains
    assert rms < 0.05  # but the loop still tracks


def test_lost_telemetry_trips_the_runners_hold(cfg):
    res = run(cfg, Method.ADAPTIVE, impairment=LinkImpairment(telemetry_loss=1.0))
    assert res.failsafe and not res.diverged and "telemetry" in res.divergence_reason
    assert res.diverged_at_s == pytest.approx(0.2, abs=0.011)


def test_lost_setpoints_trip_the_offboard_loss(cfg):
    res = run(cfg, Method.ADAPTIVE, impairment=LinkImpairment(setpoint_loss=1.0, setpoint_timeout_s=0.5))
    assert res.failsafe and "setpoint" in res.divergence_reason
    assert res.diverged_at_s == pytest.approx(0.5, abs=0.011)


def test_arrivals_never_reorder_and_respect_latency():
    u = np.random.default_rng(0).random(1000)
    a = arrival_times_s(0.01, 0.02, 0.05, u)
    assert np.all(np.diff(a) >= 0)
    assert np.all(a >= np.arange(1000) * 0.01 + 0.02)


def test_telemetry_age_and_sample():
    link = ImpairedLink(LinkImpairment(telemetry_latency_s=0.025), 0.01, 10, None)
    assert link.telemetry_at(0) == (-1, pytest.approx(0.025))  # before the first sample arrives
    sample, age = link.telemetry_at(5)
    assert sample == 2 and age == pytest.approx(0.03)  # sent at 0.02, arrived at 0.045
