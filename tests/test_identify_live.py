"""`offboard identify --connect`: the excitation schedule (pure), the excited setpoint, and the
whole excitation flight against the simulated vehicle flying a KNOWN identified inner loop, whose
parameters the fit must recover.

Tolerances: the attitude delay + lag within 15 ms (one control period, 10 ms: in lockstep a
command is known to the vehicle only at the period it was sent in, plus the fit's 5 ms grid; the
measured bias is -6 ms on each axis, the lags within 1 ms); the lag itself within 15 %; the thrust
slope within 3 % and the hover thrust within 0.005 (measured: 16.98 (PX4) and 17.24 (ArduPilot)
for 17.0, 0.520 for 0.520).
"""

from __future__ import annotations

import csv
import math
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from runner_support import ROOT, write_config

from offboard.command.errors import ConfigError
from offboard.config import loading as config_mod
from offboard.conversions import frames
from offboard.link.setpoint import AttitudeSetpoint, ThrustRange
from offboard.reference.excitation import (
    Channel,
    ExcitationRun,
    ExcitationSettings,
    Shape,
    channel_windows,
    offset_of,
    schedule,
)
from offboard.runner.excitation import excited_setpoint
from sim.vehicle_process import SimVehicle, free_port

PX4_SIH = ROOT / "configs" / "px4-sih.toml"
KNOWN = {  # different from the recorded PX4 SIH's (README), yaw and thrust included
    "source": "test: a known inner loop",
    "roll_delay_s": 0.060,
    "roll_time_constant_s": 0.080,
    "pitch_delay_s": 0.045,
    "pitch_time_constant_s": 0.120,
    "yaw_delay_s": 0.030,
    "yaw_time_constant_s": 0.250,
    "thrust_delay_s": 0.020,
    "thrust_time_constant_s": 0.040,
    "thrust_accel_per_norm_m_s2": 17.0,
    "hover_thrust_norm": 0.52,
}
EQUIVALENT_DELAY_TOL_S = 0.015
PLAIN = "figure-eight"  # the plain law (the default preset compensates the identified SIH loop)
LAG_REL_TOL = 0.15


def _settings(**over) -> ExcitationSettings:
    t = dict(config_mod.load(PX4_SIH).tables["identify"])
    t.update(over)
    return ExcitationSettings.from_table(t)


# ---- the schedule (pure) -----------------------------------------------------------------------


def test_the_schedule_excites_one_channel_at_a_time_with_rests_between():
    s = _settings()
    segs = schedule(s)
    assert [(g.channel, g.shape, round(math.degrees(g.amplitude), 6)) for g in segs[:6]] == [
        (Channel.ROLL, Shape.STEP, 5.0),
        (Channel.ROLL, Shape.STEP, -5.0),
        (Channel.PITCH, Shape.STEP, 5.0),
        (Channel.PITCH, Shape.STEP, -5.0),
        (Channel.YAW, Shape.STEP, 30.0),
        (Channel.YAW, Shape.STEP, -30.0),
    ]
    assert [(g.channel, g.shape) for g in segs[6:]] == [
        (Channel.ROLL, Shape.CHIRP),
        (Channel.PITCH, Shape.CHIRP),
        (Channel.THRUST, Shape.STEP),
        (Channel.THRUST, Shape.STEP),
    ]
    assert segs[0].start_s == pytest.approx(s.rest_s)
    for a, b in zip(segs, segs[1:]):
        assert b.start_s == pytest.approx(a.end_s + s.rest_s)  # a rest between each
        assert offset_of(segs, 0.5 * (a.end_s + b.start_s)).is_zero  # the law alone
    assert segs[-2].amplitude == pytest.approx(0.05) and segs[-1].amplitude == pytest.approx(-0.05)
    # one at a time: the offset inside a segment is that segment's channel only
    mid = offset_of(segs, segs[4].start_s + 1.0)
    assert mid.yaw_rad == pytest.approx(math.radians(30)) and mid.roll_rad == mid.pitch_rad == 0.0
    assert ExcitationRun(s).duration_s == pytest.approx(segs[-1].end_s + s.rest_s)


def test_the_chirp_sweeps_its_band_at_its_amplitude():
    s = _settings()
    chirp = schedule(s)[6]
    h = 1e-4
    ts = [chirp.start_s + k * h for k in range(int(chirp.duration_s / h))]
    vs = [chirp.value(t) for t in ts]
    assert max(abs(v) for v in vs) == pytest.approx(math.radians(3.0), rel=1e-3)

    def hz(t):
        return (chirp.phase_rad(t + 1e-6) - chirp.phase_rad(t - 1e-6)) / (2e-6 * 2 * math.pi)

    assert hz(chirp.start_s) == pytest.approx(0.2, rel=1e-4) and hz(chirp.end_s) == pytest.approx(3.0, rel=1e-4)
    assert hz(chirp.start_s + 0.5 * chirp.duration_s) == pytest.approx(math.sqrt(0.2 * 3.0), rel=1e-4)  # exponential
    crossings = [t for t, a, b in zip(ts, vs, vs[1:]) if a < 0 <= b]  # one per period
    assert 1.0 / (crossings[-1] - crossings[-2]) == pytest.approx(3.0, rel=0.1)
    assert chirp.value(chirp.end_s) == 0.0 and chirp.value(chirp.start_s - 1e-6) == 0.0


def test_the_radius_stop_ends_the_excitation_for_good():
    s = _settings()
    run = ExcitationRun(s)
    first = run.segments[0]
    off, notes = run.step(first.start_s + 0.1, 0.1)
    assert off.roll_rad == pytest.approx(math.radians(5.0)) and "excitation 1/10: roll step" in notes[0]
    t_stop = run.segments[3].start_s + 0.2  # during the second pitch step
    off, notes = run.step(t_stop, s.stop_radius_m + 0.01)
    assert off.is_zero and "excitation stopped" in notes[0]
    off, notes = run.step(run.segments[4].start_s + 0.5, 0.0)  # back near the point: still stopped
    assert off.is_zero and notes == []
    # only the segments completed before the stop are fitted
    assert set(run.windows()) == {Channel.ROLL, Channel.PITCH}
    assert run.windows()[Channel.PITCH][1] == pytest.approx(run.segments[2].end_s + s.rest_s)
    assert set(channel_windows(run.segments, s.rest_s)) == set(Channel)


def test_an_inverted_chirp_band_or_an_amplitude_out_of_range_is_refused(tmp_path):
    with pytest.raises(ValueError, match="chirp_end_hz"):
        _settings(chirp_start_hz=2.0, chirp_end_hz=1.0)
    cfg = write_config(tmp_path / "c.toml", base=PX4_SIH, identify={"attitude_step_deg": 20.0})
    with pytest.raises(ConfigError, match="identify.attitude_step_deg: must be <= 10"):
        config_mod.load(cfg)


def test_the_excited_setpoint_adds_euler_angles_turns_yaw_about_the_thrust_axis_and_respects_limits():
    R = frames.matrix_from_euler_zyx(0.02, -0.03, 1.0)
    sp = AttitudeSetpoint(frames.quat_wxyz_from_matrix(R), (0.0, 0.0, 0.0), 0.5)
    from offboard.reference.excitation import Offset

    out = excited_setpoint(sp, Offset(roll_rad=0.05), 0.5, ThrustRange(0.1, 0.9), math.radians(30))
    assert out is not None
    roll, pitch, yaw = frames.euler_zyx_from_matrix(frames.matrix_from_quat_wxyz(out.q_wxyz_ned_frd))
    assert (roll, pitch, yaw) == pytest.approx((0.07, -0.03, 1.0), abs=1e-9)
    out = excited_setpoint(sp, Offset(yaw_rad=0.5, thrust_fraction=0.1), 0.5, ThrustRange(0.1, 0.9), 0.5)
    assert out is not None and out.thrust_norm == pytest.approx(0.55)
    R2 = frames.matrix_from_quat_wxyz(out.q_wxyz_ned_frd)
    assert [R2[i] for i in (2, 5, 8)] == pytest.approx([R[i] for i in (2, 5, 8)], abs=1e-9)  # thrust axis
    assert frames.euler_zyx_from_matrix(R2)[2] == pytest.approx(1.5, abs=2e-3)
    assert excited_setpoint(sp, Offset(roll_rad=0.6), 0.5, ThrustRange(0.1, 0.9), math.radians(30)) is None
    assert excited_setpoint(sp, Offset(thrust_fraction=0.9), 0.5, ThrustRange(0.1, 0.9), 1.0) is None


# ---- the flight ----------------------------------------------------------------------------------


def _fly_identify(tmp_path: Path, personality: str) -> tuple[subprocess.CompletedProcess, Path, Path]:
    cfg = write_config(tmp_path / "known.toml", base=PX4_SIH, inner_loop=KNOWN)
    out, log_dir = tmp_path / "identified.toml", tmp_path / "run"
    with SimVehicle(personality, cfg, PLAIN, spawn="ground", lockstep=True) as v:
        cmd = [sys.executable, "-m", "offboard_cli", "identify", "--connect", v.connect, "--config", str(cfg)]
        cmd += [
            "--preset",
            PLAIN,
            "--lockstep",
            "--quiet",
            "--log-dir",
            str(log_dir),
            "--out",
            str(out),
            "--plot",
            str(tmp_path / "p"),
        ]
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    return proc, out, log_dir


@pytest.mark.parametrize("personality", ["px4", pytest.param("ardupilot", marks=pytest.mark.slow)])
def test_identify_connect_recovers_a_known_inner_loop(tmp_path, personality):
    """~16 s each (a 55 s excitation in lockstep, take-off and landing, the fit)."""
    proc, out, log_dir = _fly_identify(tmp_path, personality)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "excited: roll, pitch, yaw, thrust" in proc.stdout and "not excited" not in proc.stdout
    got = tomllib.loads(out.read_text())["inner_loop"]
    for axis in ("roll", "pitch", "yaw"):
        true_eq = KNOWN[f"{axis}_delay_s"] + KNOWN[f"{axis}_time_constant_s"]
        assert got[f"{axis}_order"] == "first"
        assert got[f"{axis}_delay_s"] + got[f"{axis}_time_constant_s"] == pytest.approx(
            true_eq, abs=EQUIVALENT_DELAY_TOL_S
        ), axis
        assert got[f"{axis}_time_constant_s"] == pytest.approx(KNOWN[f"{axis}_time_constant_s"], rel=LAG_REL_TOL)
        assert got[f"{axis}_gain"] == pytest.approx(1.0, abs=0.02)
    assert got["thrust_accel_per_norm_m_s2"] == pytest.approx(17.0, rel=0.03)
    assert got["hover_thrust_norm"] == pytest.approx(0.52, abs=0.005)
    assert len(list((tmp_path / "p").glob("inner-loop-*.png"))) == 4
    # inside the bounds all along the excitation, and landed
    cfg = config_mod.load(PX4_SIH)
    with open(log_dir / "flight.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["t"]) >= 0]
    assert len(rows) > 5000
    for r in rows:
        p = (float(r["x"]), float(r["y"]), float(r["z"]))
        assert cfg.bounds.contains(p), p
        assert math.dist(p, cfg.initial_position_enu_m) < 0.5
    assert "landed and disarmed" in (log_dir / "summary.json").read_text()


def _identify(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "offboard_cli", "identify", *args], cwd=ROOT, capture_output=True, text=True, timeout=60
    )


def test_expected_failures_end_with_one_line_and_the_runners_exit_codes(tmp_path):
    port = free_port(socket.SOCK_STREAM)  # nothing listens there
    quick = write_config(tmp_path / "quick.toml", base=PX4_SIH, runner={"connect_timeout_s": 1.0})
    p = _identify("--connect", f"tcp:127.0.0.1:{port}", "--config", str(quick), "--quiet", "--log-dir", str(tmp_path))
    assert p.returncode == 3 and "Traceback" not in p.stderr
    assert p.stderr.strip().count("\n") == 0 and "connection refused" in p.stderr
    p = _identify("--from-tlog", str(tmp_path / "none.tlog"), "--connect", "tcp:127.0.0.1:1")
    assert p.returncode == 2 and "not allowed with" in p.stderr
    p = _identify("--from-tlog", str(tmp_path / "none.tlog"), "--config", str(PX4_SIH))
    assert p.returncode == 2 and "--config is for --connect" in p.stderr and "Traceback" not in p.stderr
    bad = write_config(tmp_path / "bad.toml", base=PX4_SIH, identify={"chirp_start_hz": 2.0, "chirp_end_hz": 1.0})
    p = _identify("--connect", f"tcp:127.0.0.1:{port}", "--config", str(bad))
    assert p.returncode == 2 and "chirp_end_hz" in p.stderr and "Traceback" not in p.stderr
    wide = write_config(tmp_path / "wide.toml", base=PX4_SIH, identify={"stop_radius_m": 1.2})  # 1.2 m to z's
    p = _identify("--connect", f"tcp:127.0.0.1:{port}", "--config", str(wide))
    assert p.returncode == 2 and "must be below the hover point's distance to the nearest bound (1.20 m)" in p.stderr


def test_the_radius_stop_in_flight_leaves_the_law_holding_and_the_unexcited_channels_unidentified(tmp_path):
    """A 0.14 m radius: the roll steps carry the vehicle past it (0.16 m in the flight above), so
    the excitation stops during them (at 3.7 s, in the second), before the pitch steps; the flight
    goes on and lands; roll (its first step completed) is identified, the channels never excited
    are not, the hover thrust is. (0.12 m, used before, is reached at 2.0 s, the very end of the
    first roll step: whether that step counted as completed was a matter of one cycle.)"""
    cfg = write_config(
        tmp_path / "tight.toml",
        base=PX4_SIH,
        inner_loop=KNOWN,
        identify={"stop_radius_m": 0.14, "rest_s": 1.0, "yaw_step_s": 1.0, "chirp_s": 2.0, "thrust_step_s": 0.5},
    )
    out, log_dir = tmp_path / "identified.toml", tmp_path / "run"
    with SimVehicle("px4", cfg, PLAIN, spawn="ground", lockstep=True) as v:
        cmd = [sys.executable, "-m", "offboard_cli", "identify", "--connect", v.connect, "--config", str(cfg)]
        cmd += ["--preset", PLAIN, "--lockstep", "--log-dir", str(log_dir), "--out", str(out)]
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "excitation stopped at" in proc.stderr and "the law alone holds the position" in proc.stderr
    assert "excitation 3/10" not in proc.stderr  # no pitch step after the stop
    assert "excited: roll; not excited: pitch, yaw, thrust (stopped: 0.14 m" in proc.stdout
    table = tomllib.loads(out.read_text())["inner_loop"]
    assert table["roll_delay_s"] + table["roll_time_constant_s"] == pytest.approx(0.140, abs=EQUIVALENT_DELAY_TOL_S)
    assert not any(k.startswith(("pitch_", "yaw_", "thrust_delay")) for k in table)
    assert table["hover_thrust_norm"] == pytest.approx(0.52, abs=0.005)
    cfg_b = config_mod.load(PX4_SIH)
    with open(log_dir / "flight.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["t"]) >= 0]
    assert all(cfg_b.bounds.contains((float(r["x"]), float(r["y"]), float(r["z"]))) for r in rows)
    # the law alone brought it back: the last 5 s within 2 cm of the hover point
    tail = [r for r in rows if float(r["t"]) > float(rows[-1]["t"]) - 5.0]
    assert max(math.dist((float(r["x"]), float(r["y"]), float(r["z"])), (0, 0, 2)) for r in tail) < 0.02
