"""Inner-loop identification (offboard/identification/fit.py, offboard identify --from-tlog): known models
recovered from synthetic data with noise, and stable, explanatory fits on the recorded PX4 SIH and
ArduPilot SITL figure-eights (tests/data/*/runner-figure-eight/flight-identify.tlog, trimmed by
tests/data/trim_identify_tlog.py)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from offboard.command.errors import ConfigError
from offboard.config import loading as config_mod
from offboard.config.schema import SCHEMA
from offboard.identification import fit as idf
from offboard.identification.series import LogError, read_tlog
from offboard_cli import main
from offboard_cli.identify_common import fit_series, inner_loop_toml

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"
PX4_TLOG = DATA / "px4-sih" / "runner-figure-eight" / "flight-identify.tlog"
AP_TLOG = DATA / "ardupilot-sitl" / "runner-figure-eight" / "flight-identify.tlog"


def _excitation(seed: int, n: int = 3000):
    """Jittered 100 Hz command times and a command with steps and sines of a few degrees."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(0.01 + 0.002 * rng.uniform(-1, 1, n))
    u = 0.05 * np.sin(0.8 * t) + 0.03 * np.sin(2.7 * t) + 0.03 * np.sign(np.sin(1.3 * t + 0.3))
    return rng, t, u + 0.005 * rng.standard_normal(n)


def _measure(rng, model, t_in, u, noise, period_s=0.0102):
    t_out = np.arange(t_in[0], t_in[-1], period_s)
    return t_out, idf.predict(model, t_in, u, t_out) + noise * rng.standard_normal(t_out.size)


@pytest.mark.parametrize(("delay_s", "tau_s"), [(0.047, 0.12), (0.103, 0.149), (0.012, 0.035)])
def test_first_order_model_recovered_with_noise(delay_s, tau_s):
    rng, t_in, u = _excitation(1)
    true = idf.LagModel(idf.Order.FIRST, delay_s, 0.97, 0.01, time_constant_s=tau_s)
    t_out, y = _measure(rng, true, t_in, u, noise=0.003)  # 0.17 deg of noise on a ~3 deg signal
    fit = idf.fit_channel(t_in, u, t_out, y)
    assert fit.model.order is idf.Order.FIRST
    # 3 %, or 0.5 ms (a twentieth of the sampling period) for the shortest delay
    assert fit.model.delay_s == pytest.approx(delay_s, abs=max(0.03 * delay_s, 0.0005))
    assert fit.model.time_constant_s == pytest.approx(tau_s, rel=0.03)
    assert fit.model.gain == pytest.approx(0.97, rel=0.01)
    assert fit.identified and fit.vaf > 0.99


def test_second_order_model_recovered_and_chosen():
    rng, t_in, u = _excitation(2)
    true = idf.LagModel(idf.Order.SECOND, 0.031, 1.0, 0.0, natural_frequency_rad_s=12.0, damping=0.45)
    t_out, y = _measure(rng, true, t_in, u, noise=0.002)
    fit = idf.fit_channel(t_in, u, t_out, y)
    assert fit.model.order is idf.Order.SECOND
    assert fit.model.natural_frequency_rad_s == pytest.approx(12.0, rel=0.05)
    assert fit.model.damping == pytest.approx(0.45, rel=0.05)
    assert fit.model.delay_s == pytest.approx(0.031, abs=0.003)
    assert fit.model.equivalent_delay_s == pytest.approx(true.equivalent_delay_s, rel=0.03)


def test_thrust_channel_gives_hover_thrust_and_slope():
    rng, t_in, u = _excitation(3)
    thrust = 0.49 + 0.3 * u  # a thrust varying by about +-0.03 around hover
    true = idf.LagModel(idf.Order.FIRST, 0.02, 20.0, -20.0 * 0.49, time_constant_s=0.05)
    t_out, a_up = _measure(rng, true, t_in, thrust, noise=0.05)
    fit = idf.fit_channel(t_in, thrust, t_out, a_up, min_excitation=idf.MIN_THRUST_EXCITATION)
    assert -fit.model.offset / fit.model.gain == pytest.approx(0.49, abs=0.002)
    assert fit.model.gain == pytest.approx(20.0, rel=0.03)
    assert fit.model.delay_s == pytest.approx(0.02, abs=0.003)


def test_a_constant_command_is_not_identified():
    rng, t_in, u = _excitation(4)
    const = np.full_like(u, 0.3) + 1e-5 * rng.standard_normal(u.size)
    t_out = np.arange(t_in[0], t_in[-1], 0.01)
    y = 0.3 + 0.002 * rng.standard_normal(t_out.size)
    fit = idf.fit_channel(t_in, const, t_out, y, min_excitation=idf.MIN_ATTITUDE_EXCITATION_RAD)
    assert not fit.identified and "hardly varies" in fit.reason


def test_too_little_data_is_a_value_error():
    with pytest.raises(ValueError, match="too few"):
        idf.fit_channel(np.arange(5.0), np.zeros(5), np.arange(5.0), np.zeros(5))


def test_euler_series_matches_frames_and_unwraps_yaw():
    from offboard.conversions import frames

    yaws = np.linspace(3.0, 3.4, 5)  # crosses +pi
    q = np.array([frames.quat_wxyz_from_matrix(frames.matrix_from_euler_zyx(0.1, -0.05, y)) for y in yaws])
    e = idf.euler_series(q)
    assert np.allclose(e[:, 0], 0.1) and np.allclose(e[:, 1], -0.05)
    assert np.allclose(e[:, 2], yaws)


# ---- the recorded flights -------------------------------------------------------------------


@pytest.fixture(scope="module")
def px4():
    return read_tlog(PX4_TLOG)


@pytest.fixture(scope="module")
def ardupilot():
    return read_tlog(AP_TLOG)


@pytest.fixture(scope="module")
def px4_fit(px4):
    return fit_series(px4)


@pytest.fixture(scope="module")
def ardupilot_fit(ardupilot):
    return fit_series(ardupilot)


def test_reader_finds_the_airborne_stretch(px4, ardupilot):
    assert px4.attitude_source == "ATTITUDE" and ardupilot.attitude_source == "ATTITUDE_QUATERNION"
    for s in (px4, ardupilot):
        lo, hi = s.window_s
        assert hi - lo > 25.0
        assert s.t_cmd_s[0] < lo  # the pre-stream on the ground is left out


@pytest.mark.parametrize("which", ["px4", "ardupilot"])
def test_recorded_roll_and_pitch_explained_and_yaw_flagged(which, px4_fit, ardupilot_fit):
    fit = {"px4": px4_fit, "ardupilot": ardupilot_fit}[which]
    for axis in ("roll", "pitch"):
        ch = fit.axes[axis]
        assert ch.identified and ch.vaf > 0.98, (axis, ch)
        assert ch.model.gain == pytest.approx(1.0, abs=0.03)
        # both orders explain > 99.8 %: the second's gain is below SECOND_ORDER_MIN_VAF_GAIN
        assert ch.model.order is idf.Order.FIRST and ch.vaf_second - ch.vaf_first < idf.SECOND_ORDER_MIN_VAF_GAIN
    # a figure-eight at a constant heading commands no yaw: not identifiable, and said so
    assert not fit.axes["yaw"].identified


def test_recorded_delays_differ_as_measured(px4_fit, ardupilot_fit):
    """PX4 SIH's loop as seen from the runner lags ~100 ms more than ArduPilot SITL's."""
    for axis in ("roll", "pitch"):
        px4_lag = px4_fit.axes[axis].model.equivalent_delay_s
        ap_lag = ardupilot_fit.axes[axis].model.equivalent_delay_s
        assert 0.20 < px4_lag < 0.30 and 0.13 < ap_lag < 0.19, (axis, px4_lag, ap_lag)


@pytest.mark.parametrize("which", ["px4", "ardupilot"])
def test_two_halves_of_a_flight_agree(which, px4, ardupilot, px4_fit, ardupilot_fit):
    series, whole = {"px4": (px4, px4_fit), "ardupilot": (ardupilot, ardupilot_fit)}[which]
    lo, hi = series.window_s
    mid = 0.5 * (lo + hi)
    halves = [fit_series(series, (lo, mid)), fit_series(series, (mid, hi))]
    for axis in ("roll", "pitch"):
        lags = [h.axes[axis].model.equivalent_delay_s for h in halves]
        assert lags[0] == pytest.approx(lags[1], rel=0.10), (axis, lags)
        delays = [h.axes[axis].model.delay_s for h in halves]
        assert delays[0] == pytest.approx(delays[1], abs=0.02), (axis, delays)
        assert lags[0] == pytest.approx(whole.axes[axis].model.equivalent_delay_s, rel=0.10)
        assert all(h.axes[axis].vaf > 0.98 for h in halves)
    hovers = [h.hover_thrust_norm for h in halves]
    assert hovers[0] == pytest.approx(hovers[1], abs=0.01)


def test_hover_thrust_consistent_with_the_recordings(px4, ardupilot, px4_fit, ardupilot_fit):
    # PX4 SIH: MPC_THR_HOVER 0.5, real hover ~0.49
    assert 0.48 < px4_fit.hover_thrust_norm < 0.50
    # ArduPilot SITL: MOT_THST_HOVER 0.39 (learned); the runner's commands hover at ~0.37
    assert ardupilot_fit.hover_thrust_norm == pytest.approx(0.39, abs=0.03)
    for s, fit in ((px4, px4_fit), (ardupilot, ardupilot_fit)):
        sel = (s.t_cmd_s >= s.window_s[0]) & (s.t_cmd_s <= s.window_s[1])
        assert fit.hover_thrust_norm == pytest.approx(float(np.mean(s.thrust_norm[sel])), abs=0.005)


def test_written_table_is_a_valid_config_section(ardupilot_fit):
    table = tomllib.loads(inner_loop_toml(ardupilot_fit, source="flight.tlog"))["inner_loop"]
    assert "yaw_delay_s" not in table  # not identified: the defaults apply
    assert table["roll_delay_s"] == pytest.approx(ardupilot_fit.axes["roll"].model.delay_s, abs=1e-4)
    cfg = config_mod.load(ROOT / "configs" / "ardupilot-sitl.toml", overrides={"inner_loop": table})
    loaded = cfg.tables["inner_loop"]
    assert loaded["hover_thrust_norm"] == pytest.approx(ardupilot_fit.hover_thrust_norm, abs=1e-4)
    assert loaded["yaw_order"] == SCHEMA["inner_loop"]["yaw_order"].default


def test_inner_loop_section_is_optional_and_range_checked():
    cfg = config_mod.load(ROOT / "configs" / "px4-sih.toml", "figure-eight")  # a preset without the table
    assert cfg.tables["inner_loop"]["hover_thrust_norm"] == 0.5
    with pytest.raises(ConfigError, match="inner_loop.roll_delay_s"):
        config_mod.load(ROOT / "configs" / "px4-sih.toml", overrides={"inner_loop": {"roll_delay_s": -0.1}})
    with pytest.raises(ConfigError, match="inner_loop.hover_thrust_norm"):
        config_mod.load(ROOT / "configs" / "px4-sih.toml", overrides={"inner_loop": {"hover_thrust_norm": 1.2}})


def test_cli_prints_writes_and_plots(tmp_path, capsys):
    out = tmp_path / "inner_loop.toml"
    code = main(["identify", "--from-tlog", str(AP_TLOG), "--out", str(out), "--plot", str(tmp_path / "plots")])
    assert code == 0
    text = capsys.readouterr().out
    assert "roll" in text and "hover thrust 0.369" in text and "NOT IDENTIFIED" in text
    assert tomllib.loads(out.read_text())["inner_loop"]["roll_order"] in ("first", "second")
    pngs = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert pngs == [f"inner-loop-{c}.png" for c in ("pitch", "roll", "thrust", "yaw")]
    assert all((tmp_path / "plots" / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def test_cli_unwritable_output_is_one_line_and_exit_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["identify", "--from-tlog", str(AP_TLOG), "--out", str(blocker / "x.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err == f"offboard identify: --out {blocker / 'x.toml'}: {blocker} is not a directory"


def test_cli_accepts_the_log_directory(tmp_path, capsys):
    (tmp_path / "flight.tlog").write_bytes(AP_TLOG.read_bytes())
    assert main(["identify", "--from-tlog", str(tmp_path)]) == 0
    assert "yaw    NOT IDENTIFIED" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("content", "expect"),
    [(None, "no such file"), (b"not a tlog at all\n" * 50, "SET_ATTITUDE_TARGET"), (b"", "SET_ATTITUDE_TARGET")],
)
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys, content, expect):
    path = tmp_path / "bad.tlog"
    if content is not None:
        path.write_bytes(content)
    assert main(["identify", "--from-tlog", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and expect in err and err.startswith("offboard identify:")


def test_reader_rejects_a_ground_only_log(tmp_path):
    """Commands while the vehicle never leaves the ground: no airborne stretch."""
    import struct

    from offboard.link.mav import mavlink

    mav = mavlink().MAVLink(None, srcSystem=255, srcComponent=190)
    veh = mavlink().MAVLink(None, srcSystem=1, srcComponent=1)
    frames_out = bytearray()
    for k in range(300):
        t = 1000.0 + 0.01 * k
        sat = mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.2).pack(mav)
        att = veh.attitude_quaternion_encode(k * 10, 1, 0, 0, 0, 0, 0, 0).pack(veh)
        pos = veh.local_position_ned_encode(k * 10, 0, 0, 0, 0, 0, 0).pack(veh)
        for buf in (sat, att, pos):
            frames_out += struct.pack(">Q", int(t * 1e6)) + buf
    path = tmp_path / "ground.tlog"
    path.write_bytes(bytes(frames_out))
    with pytest.raises(LogError, match="no airborne stretch"):
        read_tlog(path)
    assert math.isfinite(read_tlog.__code__.co_firstlineno)  # the reader itself stayed importable


def _synthetic_flight_tlog(path: Path, roll_model, pitch_model, local_position: bool = True) -> None:
    """A flight tlog with known attitude dynamics: our SET_ATTITUDE_TARGET at 100 Hz (a heading of
    1.2 rad NED), the vehicle's ODOMETRY (attitude through the models) and LOCAL_POSITION_NED
    (climbing to 2 m, then holding)."""
    import struct

    from offboard.conversions import frames
    from offboard.link.mav import mavlink

    link = mavlink()
    gcs, veh = link.MAVLink(None, srcSystem=255, srcComponent=190), link.MAVLink(None, srcSystem=1, srcComponent=1)
    t_cmd = 1000.0 + 0.01 * np.arange(2500)
    s = t_cmd - t_cmd[0]
    roll = 0.05 * np.sin(1.1 * s) + 0.03 * np.sign(np.sin(0.7 * s))
    pitch = -0.04 * np.sin(0.9 * s + 1.0) + 0.02 * np.sign(np.sin(1.9 * s))
    t_out = t_cmd + 0.004
    roll_y, pitch_y = idf.predict(roll_model, t_cmd, roll, t_out), idf.predict(pitch_model, t_cmd, pitch, t_out)
    z = -np.clip(t_out - t_cmd[0], 0.0, 2.0)
    vz = np.where(t_out - t_cmd[0] < 2.0, -1.0, 0.0)
    R = [frames.matrix_from_euler_zyx(r, p, 1.2) for r, p in zip(roll_y, pitch_y)]
    vel_frd = [(R[k][6] * vz[k], R[k][7] * vz[k], R[k][8] * vz[k]) for k in range(t_out.size)]  # R^T (0, 0, vz)
    buf = bytearray()
    nan21 = [math.nan] * 21
    for k in range(t_cmd.size):
        q_cmd = frames.quat_wxyz_from_matrix(frames.matrix_from_euler_zyx(roll[k], pitch[k], 1.2))
        q_veh = frames.quat_wxyz_from_matrix(frames.matrix_from_euler_zyx(roll_y[k], pitch_y[k], 1.2))
        sat = gcs.set_attitude_target_encode(0, 1, 1, 7, list(q_cmd), 0, 0, 0, 0.5).pack(gcs)
        odo = veh.odometry_encode(
            k * 10000, link.MAV_FRAME_LOCAL_NED, link.MAV_FRAME_BODY_FRD, 0, 0, z[k], list(q_veh), *vel_frd[k], 0, 0, 0,
            nan21, nan21,
        ).pack(veh)  # fmt: skip
        buf += struct.pack(">Q", int(t_cmd[k] * 1e6)) + sat + struct.pack(">Q", int(t_out[k] * 1e6)) + odo
        if local_position and k % 3 == 0:
            pos = veh.local_position_ned_encode(k * 10, 0, 0, z[k], 0, 0, vz[k]).pack(veh)
            buf += struct.pack(">Q", int(t_out[k] * 1e6)) + pos
    path.write_bytes(bytes(buf))


@pytest.mark.parametrize("local_position", [True, False])
def test_known_models_recovered_through_a_tlog(tmp_path, local_position):
    """End to end through the reader and the frames: quaternions in, Euler angles fitted; the
    height from LOCAL_POSITION_NED, or from ODOMETRY when the vehicle sends only that."""
    roll_model = idf.LagModel(idf.Order.FIRST, 0.06, 1.0, 0.0, time_constant_s=0.11)
    pitch_model = idf.LagModel(idf.Order.SECOND, 0.04, 1.0, 0.0, natural_frequency_rad_s=10.0, damping=0.5)
    path = tmp_path / "synthetic.tlog"
    _synthetic_flight_tlog(path, roll_model, pitch_model, local_position)
    series = read_tlog(path)
    assert series.attitude_source == "ODOMETRY"
    assert series.window_s[0] == pytest.approx(series.t_cmd_s[0] + 0.5 + 1.0, abs=0.05)  # 0.5 m up, + EDGE_S
    climbing = series.t_pos_s < series.t_cmd_s[0] + 1.9
    assert np.allclose(series.vz_ned_m_s[climbing & (series.t_pos_s > series.t_cmd_s[0] + 0.1)], -1.0, atol=1e-3)
    fit = fit_series(series)
    roll, pitch = fit.axes["roll"].model, fit.axes["pitch"].model
    assert roll.order is idf.Order.FIRST
    assert roll.delay_s == pytest.approx(0.06, rel=0.03) and roll.time_constant_s == pytest.approx(0.11, rel=0.03)
    assert pitch.order is idf.Order.SECOND
    assert pitch.natural_frequency_rad_s == pytest.approx(10.0, rel=0.03) and pitch.damping == pytest.approx(
        0.5, rel=0.03
    )
    assert not fit.axes["yaw"].identified  # the heading is held
