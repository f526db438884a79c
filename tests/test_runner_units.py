"""Runner pieces without a vehicle: settings from the config schema, the typed cycle record and its
CSV columns, timing figures, the flight record's time axis and phases."""

import math
from dataclasses import MISSING, fields

import pytest
from runner_support import write_config

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.config.schema import SCHEMA
from offboard.records.flight_log import flight_record, format_metrics, scenario_record
from offboard.records.record import COLUMNS
from offboard.runner import (
    EXIT_CODES,
    FLIGHT_COLUMNS,
    CycleRecord,
    Outcome,
    Pacing,
    Phase,
    RunnerSettings,
    Timing,
)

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


def test_settings_hold_every_runner_key_of_the_schema_and_declare_no_defaults():
    names = {f.name for f in fields(RunnerSettings)}
    assert set(SCHEMA["runner"]) <= names
    assert names - set(SCHEMA["runner"]) == {
        "rate_hz",
        "duration_s",
        "pacing",
        "autopilot",
        "baseline",
        "takeoff_place_enu_m",
        "law",
    }
    assert all(f.default is MISSING and f.default_factory is MISSING for f in fields(RunnerSettings))
    s = RunnerSettings.from_config(CFG)
    for key, value in CFG.tables["runner"].items():
        assert getattr(s, key) == value, key


def test_a_default_comes_from_the_schema(tmp_path):
    cfg = config.load(write_config(tmp_path / "c.toml", runner={"land_timeout_s": 12.0}))
    s = RunnerSettings.from_config(cfg)
    assert s.land_timeout_s == 12.0
    assert s.settle_timeout_s == SCHEMA["runner"]["settle_timeout_s"].default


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


def test_timing_summary():
    t = Timing(periods_s=[0.01, 0.011, 0.009, 0.01], compute_s=[1e-4, 2e-4], telemetry_age_s=[1e-3, 3e-3])
    s = t.summary(0.01)
    assert s["cycles"] == 2 and s["period_mean_s"] == pytest.approx(0.01)
    assert s["period_jitter_max_s"] == pytest.approx(0.001)
    assert s["compute_s"]["max"] == pytest.approx(2e-4) and s["send_s"] is None


def cycle(t_flight_s: float, phase: Phase, **kw) -> CycleRecord:
    values = dict(
        pos_enu_m=(1.0, 2.0, 3.0),
        vel_enu_m_s=(0.1, 0.2, 0.3),
        pos_ref_enu_m=(1.5, 2.5, 3.5),
        roll_rad=0.01,
        pitch_rad=0.02,
        yaw_enu_rad=0.03,
        yaw_ref_enu_rad=0.0,
        eta_hat_m_s2=(0.0, 0.0, 0.0),
        disturbance_hat_m_s2=(0.0, 0.0, 0.2),
        phase=phase,
        t_flight_s=t_flight_s,
        t_vehicle_s=100.0 + t_flight_s,
        age_position_s=0.001,
        age_attitude_s=0.002,
    )
    values.update(kw)
    return CycleRecord(**values)


def test_the_csv_columns_come_from_the_records_fields():
    assert FLIGHT_COLUMNS[: len(COLUMNS)] == COLUMNS  # the in-process study's columns first, in order
    assert FLIGHT_COLUMNS[len(COLUMNS) :] == (
        "phase",
        "t_flight",
        "t_vehicle",
        "q_ned_frd_w",
        "q_ned_frd_x",
        "q_ned_frd_y",
        "q_ned_frd_z",
        "thrust_norm",
        "rate_frd_x",
        "rate_frd_y",
        "rate_frd_z",
        "age_position_s",
        "age_attitude_s",
        "compute_s",
        "x_true",
        "y_true",
        "z_true",
        "hover_thrust_hat",
        "x_pred",
        "y_pred",
        "z_pred",
        "age_s",
        "horizon_s",
    )
    row = dict(zip(FLIGHT_COLUMNS, cycle(1.25, Phase.SCENARIO, thrust_n=19.6, compute_s=1e-4).csv_row(1.0)))
    assert len(row) == len(FLIGHT_COLUMNS)
    assert row["t"] == pytest.approx(0.25) and row["t_flight"] == 1.25 and row["t_vehicle"] == 101.25
    assert (row["x"], row["vz"], row["z_d"], row["psi"], row["U1"]) == (1.0, 0.3, 3.5, 0.03, 19.6)
    assert row["d_hat_p_z"] == 0.2 and row["phase"] == 2.0 and row["compute_s"] == 1e-4
    # what an autopilot does not report, and a cycle without a command, is NaN
    assert all(math.isnan(row[c]) for c in ("U2", "eta_a_x", "tau_hat_z", "tilt_limited", "q_ned_frd_w", "rate_frd_z"))
    assert all(math.isnan(row[c]) for c in ("x_true", "y_true", "z_true"))  # no ground truth (a real vehicle)


def test_flight_record_time_axis_and_phases():
    rows = [cycle(0.01 * k, Phase.TRANSFER if k < 4 else Phase.SCENARIO) for k in range(10)]
    rec = flight_record(rows, scenario_t0_s=0.04)
    assert rec.columns == FLIGHT_COLUMNS
    assert rec.column("t")[0] == pytest.approx(-0.04) and rec.column("t")[4] == pytest.approx(0.0)
    assert rec.column("t_flight")[9] == pytest.approx(0.09)
    scn = scenario_record(rec)
    assert len(scn) == 6 and scn.column("t")[0] == pytest.approx(0.0)


def test_metrics_text_without_a_scenario():
    assert format_metrics(None) == "no scenario flown: no metrics"
