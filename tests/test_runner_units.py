"""Runner pieces without a vehicle: settings validation, the flight clock's dt, timing figures, the
flight record's time axis and phases."""

import math

import pytest
from runner_support import write_config

from offboard import config
from offboard.config import ConfigError
from offboard.flight_log import FLIGHT_COLUMNS, flight_record, format_metrics, scenario_record
from offboard.link.link import Link
from offboard.link.endpoint import parse_endpoint
from offboard.record import COLUMNS
from offboard.runner import EXIT_CODES, Outcome, Pacing, Runner, RunnerSettings, Timing, _FaultRaised

CFG = config.load()


def test_settings_from_config_and_command_line():
    s = RunnerSettings.from_config(CFG)
    assert (s.rate_hz, s.duration_s, s.pacing) == (100.0, 50.0, Pacing.REALTIME)
    assert (s.hover_thrust_source, s.end_action, s.origin_altitude_m) == ("config", "hold", 2.5)
    s = RunnerSettings.from_config(CFG, rate_hz=250, duration_s=5, pacing=Pacing.LOCKSTEP, autopilot="px4")
    assert (s.rate_hz, s.duration_s, s.autopilot) == (250.0, 5.0, "px4")
    for bad in (49.0, 251.0, math.nan):
        with pytest.raises(ConfigError, match="50..250 Hz"):
            RunnerSettings.from_config(CFG, rate_hz=bad)
    with pytest.raises(ConfigError, match="duration"):
        RunnerSettings.from_config(CFG, duration_s=0)


def test_prestream_below_a_second_is_refused_at_load(tmp_path):
    with pytest.raises(ConfigError, match="runner.prestream_s: must be >= 1"):
        config.load(write_config(tmp_path / "c.toml", runner={"prestream_s": 0.5}))


@pytest.mark.parametrize("hover", [1.0, 0.0, 1.5])
def test_a_hover_thrust_outside_the_open_unit_interval_is_refused_at_load(tmp_path, hover):
    # the schema is the one place of the runner's ranges: it used to accept 1.0 that the runner refused
    with pytest.raises(ConfigError, match=r"runner.hover_thrust_norm: must be in \(0, 1\)"):
        config.load(write_config(tmp_path / "c.toml", runner={"hover_thrust_norm": hover}))


def test_unknown_runner_key_is_refused_at_load(tmp_path):
    with pytest.raises(ConfigError, match="runner.failsafe: unknown key"):
        config.load(write_config(tmp_path / "c.toml", runner={"failsafe": "land"}))
    with pytest.raises(ConfigError, match="runner.end_action"):
        config.load(write_config(tmp_path / "c.toml", runner={"end_action": "crash"}))


def test_exit_codes_are_distinct():
    assert EXIT_CODES[Outcome.COMPLETED] == 0
    assert len(set(EXIT_CODES.values())) == len(EXIT_CODES)


def test_control_dt_follows_the_vehicle_clock():
    r = Runner(CFG, RunnerSettings.from_config(CFG), Link(parse_endpoint("udpin:127.0.0.1:1")), handle_signals=False)
    assert r._control_dt(10.0) == pytest.approx(0.01)  # the first step: the nominal period
    assert r._control_dt(10.01) == pytest.approx(0.01)
    assert r._control_dt(10.01) == 0.0  # the same sample twice: nothing elapsed
    assert r._control_dt(10.5) == pytest.approx(0.2)  # a gap is capped at the staleness limit
    with pytest.raises(_FaultRaised, match="clock went back"):
        r._control_dt(10.4)


def test_timing_summary():
    t = Timing(periods_s=[0.01, 0.011, 0.009, 0.01], compute_s=[1e-4, 2e-4], telemetry_age_s=[1e-3, 3e-3])
    s = t.summary(0.01)
    assert s["cycles"] == 2 and s["period_mean_s"] == pytest.approx(0.01)
    assert s["period_jitter_max_s"] == pytest.approx(0.001)
    assert s["compute_s"]["max"] == pytest.approx(2e-4) and s["send_s"] is None


def test_flight_record_time_axis_and_phases():
    n_extra = len(FLIGHT_COLUMNS) - len(COLUMNS) - 1  # the runner's row has no t_flight copy
    rows = []
    for k in range(10):
        tf = 0.01 * k
        phase = 0.0 if k < 4 else 2.0
        rows.append((tf,) + (0.0,) * (len(COLUMNS) - 1) + (phase,) + (0.0,) * (n_extra - 2) + (1e-4,))
    rec = flight_record(rows, scenario_t0_s=0.04)
    assert rec.columns == FLIGHT_COLUMNS
    assert rec.column("t")[0] == pytest.approx(-0.04) and rec.column("t")[4] == pytest.approx(0.0)
    assert rec.column("t_flight")[9] == pytest.approx(0.09)
    scn = scenario_record(rec)
    assert len(scn) == 6 and scn.column("t")[0] == pytest.approx(0.0)


def test_metrics_text_without_a_scenario():
    assert format_metrics(None) == "no scenario flown: no metrics"
