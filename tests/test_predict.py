"""The simulated vehicle that imitates a real one: the identified inner loop instead of the paper's
attitude law (sim/inner_loop_model.py) and the estimate's error (sim/estimate_error.py)."""

from __future__ import annotations

import bisect
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.command.errors import ConfigError
from offboard.config import loading as config_mod
from offboard.control.types import AttitudeThrustCommand
from offboard.conversions.frames import (
    R_enu_from_flu_of,
    R_ned_from_frd_of,
    euler_zyx_from_matrix,
    matrix_from_euler_zyx,
)
from offboard.link.modes import Px4MainMode
from sim.dynamics import PlantState
from sim.estimate_error import EstimateError, EstimateErrorParams
from sim.inner_loop_model import AxisModel, InnerLoopModel, InnerLoopModelParams
from sim.params import hover_thrust_norm
from sim.personality_px4 import attitude_rate_feedforward_flu
from sim.setpoint import ExternalSetpoint
from sim.testing import VehicleThread, command_ack, q_of_euler_ned, set_attitude_target, wait_heartbeat
from sim.vehicle import Vehicle, VehicleOptions, VehicleParams, reported_state

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parent.parent
PX4 = ROOT / "configs" / "px4-sih.toml"
ARDUPILOT = ROOT / "configs" / "ardupilot-sitl.toml"
PREDICTED = "figure-eight-predicted"
LEVEL_NED = matrix_from_euler_zyx(0.0, 0.0, 0.0)


def _params(roll: AxisModel, thrust_delay_s=0.0, thrust_tau_s=0.05) -> InnerLoopModelParams:
    return InnerLoopModelParams(
        roll, AxisModel(), AxisModel(), thrust_delay_s, thrust_tau_s, 19.6133, 0.5, 20.0, 1.0, 9.80665
    )


def _roll_step(model: InnerLoopModel, roll_rad: float, n: int, thrust_n: float = 9.80665) -> list[float]:
    cmd = AttitudeThrustCommand(thrust_n, R_enu_from_flu_of(matrix_from_euler_zyx(roll_rad, 0.0, 0.0)))
    return [euler_zyx_from_matrix(R_ned_from_frd_of(model.step(cmd)[0]))[0] for _ in range(n)]


def test_first_order_axis_is_delay_then_lag():
    """1 kHz: nothing for 103 ms, then 1 - exp(-t / 0.149) of gain * step."""
    m = InnerLoopModel(_params(AxisModel("first", 0.103, 0.149, gain=0.989)), 0.001, R_enu_from_flu_of(LEVEL_NED))
    roll = _roll_step(m, 0.1, 1000)
    assert max(abs(r) for r in roll[:103]) == 0.0
    for t_s in (0.05, 0.149, 0.4):
        expected = 0.0989 * (1.0 - math.exp(-t_s / 0.149))
        assert roll[102 + round(t_s * 1000)] == pytest.approx(expected, rel=0.01)


def test_second_order_axis_overshoots_by_its_damping():
    """zeta 0.5: the step overshoots by exp(-pi zeta / sqrt(1 - zeta^2)) = 16.3 %."""
    m = InnerLoopModel(
        _params(AxisModel("second", 0.02, natural_frequency_rad_s=30.0, damping=0.5)),
        0.001,
        R_enu_from_flu_of(LEVEL_NED),
    )
    roll = _roll_step(m, 0.1, 1000)
    assert max(abs(r) for r in roll[:20]) == 0.0
    assert max(roll) / 0.1 - 1.0 == pytest.approx(0.163, abs=0.01)
    assert roll[-1] == pytest.approx(0.1, rel=1e-3)


def test_yaw_turns_the_short_way_and_thrust_lags():
    yaw0 = math.radians(175.0)
    R0 = R_enu_from_flu_of(matrix_from_euler_zyx(0.0, 0.0, yaw0))
    m = InnerLoopModel(_params(AxisModel()), 0.001, R0)
    cmd = AttitudeThrustCommand(20.0, R_enu_from_flu_of(matrix_from_euler_zyx(0.0, 0.0, math.radians(-175.0))))
    yaws, thrusts = [], []
    for _ in range(1000):
        R, _rate, thrust_n = m.step(cmd)
        yaws.append(euler_zyx_from_matrix(R_ned_from_frd_of(R))[2])
        thrusts.append(thrust_n)
    assert all(abs(y) > math.radians(174.9) for y in yaws)  # through 180 deg, never through 0
    assert yaws[-1] == pytest.approx(math.radians(-175.0), abs=1e-3)
    # T 0 -> 1 through tau 0.05 s; force m (a (T - hover) + g) = 19.6 N at T = 1 on this 1 kg vehicle
    assert thrusts[49] == pytest.approx(19.6133 * (1.0 - math.exp(-0.05 / 0.05)), rel=0.02)
    assert thrusts[-1] == pytest.approx(19.6133, rel=1e-3)


def test_estimate_error_is_seeded_filtered_noise_of_the_configured_rms_and_time_constant():
    p = EstimateErrorParams(0.2, 0.5, 2.0, 0.0, seed=7)
    dt, n = 0.01, 200_000
    a, b = EstimateError(p, dt), EstimateError(p, dt)
    xs, zs = [], []
    for _ in range(n):
        a.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        b.step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        xs.append(a.offset_enu_m[0])
        zs.append(a.offset_enu_m[2])
    assert a.offset_enu_m == b.offset_enu_m  # seeded: reproducible
    assert math.sqrt(sum(x * x for x in xs) / n) == pytest.approx(0.2, rel=0.1)
    assert math.sqrt(sum(z * z for z in zs) / n) == pytest.approx(0.5, rel=0.1)
    lag = round(2.0 / dt)  # autocorrelation at one time constant: 1/e
    acf = sum(xs[i] * xs[i + lag] for i in range(n - lag)) / sum(x * x for x in xs[: n - lag])
    assert acf == pytest.approx(math.exp(-1.0), abs=0.08)
    assert (
        EstimateError(EstimateErrorParams(0.2, 0.5, 2.0, seed=8), dt).offset_enu_m != EstimateError(p, dt).offset_enu_m
    )


def test_estimate_lag_reports_the_truth_of_lag_s_ago():
    e = EstimateError(EstimateErrorParams(lag_s=0.03), 0.01)
    for k in range(10):
        e.step((0.1 * k, 0.0, 0.0), (1.0 * k, 0.0, 0.0))
    est = e.apply(PlantState((0.9, 0.0, 0.0), (9.0, 0.0, 0.0)))
    assert est.pos_enu_m == (pytest.approx(0.6), 0.0, 0.0)
    assert est.vel_enu_m_s[0] == pytest.approx(6.0)


def _vehicle(path: Path, preset: str | None, vehicle: dict | None = None) -> Vehicle:
    cfg = config_mod.load(path, preset, overrides={"vehicle": vehicle} if vehicle else None)
    return Vehicle(cfg, VehicleOptions(personality="px4", spawn="hover"))


def test_the_plain_presets_keep_the_papers_law_and_the_true_estimate():
    """(The SITL configs' default preset is the compensated one, which flies the predicted vehicle.)"""
    for path, preset in ((PX4, "figure-eight"), (ARDUPILOT, "circle"), (ROOT / "configs" / "paper.toml", None)):
        v = _vehicle(path, preset)
        assert v.airframe.inner_model_params is None and v.estimate_error is None
    v = _vehicle(PX4, PREDICTED)
    assert v.airframe.inner_model_params is not None and v.estimate_error is not None
    assert _vehicle(PX4, PREDICTED, {"inner_loop": "paper"}).airframe.inner_model_params is None
    assert (
        _vehicle(PX4, "figure-eight", {"inner_loop": "identified"}).airframe.inner_model_params is not None
    )  # the table's defaults


def test_prediction_keys_are_range_checked():
    for key, bad in (("estimate_seed", 1.5), ("estimate_seed", -1), ("estimate_lag_s", -0.1), ("inner_loop", "fast")):
        with pytest.raises(ConfigError, match=f"vehicle.{key}"):
            config_mod.load(PX4, overrides={"vehicle": {key: bad}})


def test_loopback_attitude_step_shows_the_identified_delay_and_lag():
    """PX4 SIH's identified roll (delay 103 ms, tau 149 ms, gain 0.989) over MAVLink in lockstep:
    ATTITUDE stays level for the delay, then follows the first-order lag."""
    vt = VehicleThread("px4", spawn="hover", lockstep=True)
    vt.cfg = config_mod.load(PX4, PREDICTED)  # the harness's config, before it starts the vehicle
    hover = 0.4903
    with vt:
        c = vt.client
        wait_heartbeat(c)
        _steps(c, 2, thrust=hover)
        assert (
            command_ack(
                c, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Px4MainMode.OFFBOARD, 0
            ).result
            == mav.MAV_RESULT_ACCEPTED
        )
        before = _steps(c, 30, thrust=hover)
        t0_ms = before[-1].time_boot_ms  # the state the roll command starts from
        att = _steps(c, 100, q_wxyz=q_of_euler_ned(0.1, 0.0, 0.0), thrust=hover, type_mask=7)
    roll = {m.time_boot_ms - t0_ms: m.roll for m in att}
    assert max(abs(roll[t]) for t in range(10, 101, 10)) < 1e-3  # the 103 ms delay
    for t_ms in (150, 250, 400, 700):
        expected = 0.0989 * (1.0 - math.exp(-(t_ms - 103) / 149.0))
        assert roll[t_ms] == pytest.approx(expected, abs=0.0015), t_ms


def _steps(conn, n: int, **sp) -> list:
    """Lockstep: n setpoints, each answered by that step's ATTITUDE; returns the ATTITUDE messages."""
    out = []
    for _ in range(n):
        set_attitude_target(conn, **sp)
        m = conn.recv_match(type="ATTITUDE", blocking=True, timeout=2.0)
        assert m is not None, "no ATTITUDE after a lockstep setpoint"
        out.append(m)
    return out


def _ramp_model(roll: AxisModel, rate_rad_s: float, with_rate: bool, n: int) -> list[float]:
    """1 kHz: the roll command ramps at rate_rad_s from level, sent with (or without) its rate."""
    m = InnerLoopModel(_params(roll), 0.001, R_enu_from_flu_of(LEVEL_NED))
    out = []
    for k in range(n):
        R_d = R_enu_from_flu_of(matrix_from_euler_zyx(rate_rad_s * k * 0.001, 0.0, 0.0))
        rate_flu = (rate_rad_s if with_rate else 0.0, 0.0, 0.0)  # roll: FRD x = FLU x
        out.append(
            euler_zyx_from_matrix(R_ned_from_frd_of(m.step(AttitudeThrustCommand(9.80665, R_d, rate_flu))[0]))[0]
        )
    return out


@pytest.mark.parametrize("order", ["first", "second"])
def test_a_ramp_with_its_rate_is_followed_with_the_delay_only(order):
    """dy/dt = (u - y) / tau + w_ff (second order: + 2 zeta wn w_ff): a ramp sent with its matching
    rate has no lag behind the delayed command; without it, tau (2 zeta / wn) behind."""
    axis = AxisModel(order, 0.03, 0.13, natural_frequency_rad_s=12.0, damping=0.8)
    lag_s = 0.13 if order == "first" else 2 * 0.8 / 12.0
    r = 0.5
    with_rate, without = _ramp_model(axis, r, True, 800), _ramp_model(axis, r, False, 800)
    k = 799  # 0.8 s: the ramp's delayed command is r (t - delay)
    delayed = r * (k - 30) * 0.001
    # within 1 mrad (the discrete hold and Euler step leave 0.3 to 0.5 mrad) of 65 mrad without
    assert delayed - with_rate[k] == pytest.approx(0.0, abs=1e-3)
    assert delayed - without[k] == pytest.approx(r * lag_s, rel=0.05)


def _roll_ramp_over_mavlink(
    personality: str, config: Path, hover: float, with_rate: bool, preset: str | None = PREDICTED
) -> dict[int, float]:
    """The preset's vehicle in lockstep: 20 level steps, then a roll ramp of 0.5 rad/s for 0.45 s,
    sent with its matching body rate or with zero rates (type_mask 0 either way: the rates are not
    masked). Returns roll (rad) by ms since the ramp's first command."""
    vt = VehicleThread(personality, spawn="hover", lockstep=True)
    vt.cfg = config_mod.load(config, preset)
    r = 0.5
    with vt:
        c = vt.client
        wait_heartbeat(c)
        if personality == "px4":
            _steps(c, 2, thrust=hover)
            mode = (mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Px4MainMode.OFFBOARD, 0)
            assert command_ack(c, *mode).result == mav.MAV_RESULT_ACCEPTED
        else:
            c.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8.0, mav.MAV_PARAM_TYPE_INT32)  # thrust is thrust
            assert c.recv_match(type="PARAM_VALUE", blocking=True, timeout=3.0) is not None
            c.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_ALL, 100, 1)
        t0_ms = _steps(c, 20, thrust=hover)[-1].time_boot_ms
        att = []
        for k in range(45):
            roll_c = r * 0.01 * k
            rates = (r if with_rate else 0.0, 0.0, 0.0)
            att += _steps(c, 1, q_wxyz=q_of_euler_ned(roll_c, 0.0, 0.0), thrust=hover, type_mask=0, rates_frd=rates)
    return {m.time_boot_ms - t0_ms: m.roll for m in att}


def _ramp_lag_rad(roll: dict[int, float], delay_s: float, t_ms: int) -> float:
    """How far the roll is behind the delayed ramp r (t - delay) at t_ms (the command steps every
    10 ms and holds: its mean is 5 ms behind the ramp it samples)."""
    return 0.5 * (t_ms / 1000.0 - delay_s - 0.005) - roll[t_ms]


@pytest.mark.parametrize(
    ("personality", "config", "hover", "delay_s", "tau_s", "ff_used"),
    [("px4", PX4, 0.4903, 0.103, 0.149, False), ("ardupilot", ARDUPILOT, 0.369, 0.030, 0.130, True)],
)
def test_roll_ramp_rate_feedforward_over_mavlink(personality, config, hover, delay_s, tau_s, ff_used):
    """ArduPilot uses SET_ATTITUDE_TARGET's roll rate as feed-forward (the lag disappears, only the
    delay is left); PX4 ignores roll and pitch rates with an attitude (the lag stays)."""
    without = _roll_ramp_over_mavlink(personality, config, hover, False)
    with_rate = _roll_ramp_over_mavlink(personality, config, hover, True)
    t_ms = 440
    expected_lag = 0.5 * tau_s * (1.0 - math.exp(-(t_ms / 1000.0 - delay_s) / tau_s))
    assert _ramp_lag_rad(without, delay_s, t_ms) == pytest.approx(expected_lag, rel=0.1)
    if ff_used:
        assert abs(_ramp_lag_rad(with_rate, delay_s, t_ms)) < 0.1 * expected_lag
    else:
        assert with_rate[t_ms] == pytest.approx(without[t_ms], abs=1e-6)


def test_each_personality_keeps_the_rates_its_autopilot_uses_as_feedforward():
    """The seam both inner loops (the identified model and the paper's law) read: PX4 with an
    attitude keeps the yaw rate only, ArduPilot all three; without an attitude both fly all three
    as the rate setpoint."""
    R = R_enu_from_flu_of(LEVEL_NED)
    rates = (0.1, -0.2, -0.3)
    px4 = ExternalSetpoint(R, rates, 10.0, rate_feedforward_flu_rad_s=attitude_rate_feedforward_flu(rates))
    assert px4.feedforward_flu_rad_s == (0.0, 0.0, -0.3)
    assert ExternalSetpoint(R, rates, 10.0).feedforward_flu_rad_s == rates  # ArduPilot
    assert replace(px4, R_enu_from_flu_d=None).feedforward_flu_rad_s == rates  # rates only


def test_velocity_bias_is_in_the_reported_velocity_only():
    """estimate_velocity_bias_m_s: the estimate's velocity is off by it, its position is not, and
    a truth message (SIM_STATE) stays true."""
    truth = PlantState((1.0, 2.0, 3.0), (0.5, -0.5, 0.1))
    bias = (0.011, -0.016, 0.0)
    est = reported_state(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, truth, None, None, 0.0, bias)
    assert est.pos_enu_m == truth.pos_enu_m
    assert est.vel_enu_m_s == pytest.approx((0.511, -0.516, 0.1))
    assert reported_state(mav.MAVLINK_MSG_ID_SIM_STATE, truth, None, None, 0.0, bias) == truth
    assert reported_state(mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, truth, None, None, 0.0) == truth  # off


def test_velocity_bias_key_is_a_vector_and_off_by_default():
    assert _vehicle(ARDUPILOT, "circle").estimate_velocity_bias_enu_m_s == (0.0, 0.0, 0.0)
    assert _vehicle(ARDUPILOT, PREDICTED).estimate_velocity_bias_enu_m_s == (0.011, -0.016, 0.0)
    with pytest.raises(ConfigError, match="vehicle.estimate_velocity_bias_m_s"):
        config_mod.load(ARDUPILOT, overrides={"vehicle": {"estimate_velocity_bias_m_s": [0.0, 0.0]}})


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_ardupilot_prediction_is_within_30_percent_of_the_recorded_flight(tmp_path):
    """`offboard sim` with ArduPilot SITL's predicted preset (seed 1): RMS vs estimate over t >= 10 s
    within 30 % of the recorded runner flight's 19.4 mm (benchmarks/bench_predict.py prints more)."""
    out = tmp_path / "sim.json"
    cmd = [sys.executable, "-m", "offboard_cli", "sim", "--config", str(ARDUPILOT), "--preset", PREDICTED]
    cmd += ["--personality", "ardupilot", "--log-dir", str(tmp_path / "logs"), "--json", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT, timeout=280)
    rms_m = json.loads(out.read_text())["truth"]["rms_vs_estimate_m"]
    assert abs(rms_m / 0.0194 - 1.0) <= 0.30, rms_m


@pytest.mark.parametrize(("personality", "config"), [("px4", PX4), ("ardupilot", ARDUPILOT)])
def test_the_papers_attitude_law_uses_the_rates_its_personality_keeps(personality, config):
    """The configs without the predicted preset fly the paper's law: it tracks a ramp's matching
    rate as feed-forward on ArduPilot (the lag goes: 78 mrad to under 1), not on PX4 (unchanged)."""
    plain = "figure-eight" if personality == "px4" else "circle"
    cfg = config_mod.load(config, plain)
    hover = hover_thrust_norm(cfg.plant.mass_kg, cfg.plant.gravity_m_s2, VehicleParams.from_config(cfg).max_thrust_n)
    without = _roll_ramp_over_mavlink(personality, config, hover, False, preset=plain)
    with_rate = _roll_ramp_over_mavlink(personality, config, hover, True, preset=plain)
    lag_without = _ramp_lag_rad(without, 0.0, 440)
    assert lag_without > 0.05  # the law lags a ramp it is not told the rate of
    if personality == "ardupilot":
        assert abs(_ramp_lag_rad(with_rate, 0.0, 440)) < 0.05 * lag_without
    else:
        assert with_rate[440] == pytest.approx(without[440], abs=1e-6)


def _mean_velocity_bias_ned_mm_s(tlog: Path, t0_boot_s: float, t1_boot_s: float) -> tuple[list, list]:
    """Over [t0, t1] of the vehicle's boot clock: LOCAL_POSITION_NED's mean velocity minus its
    position's net displacement over the span, and minus SIM_STATE's true velocity (at arrival
    time), north and east, mm/s."""
    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    est, true = [], []
    while (m := conn.recv_match(type=["LOCAL_POSITION_NED", "SIM_STATE"])) is not None:
        if m.get_type() == "SIM_STATE":
            true.append((m._timestamp, m.vn, m.ve))
        elif t0_boot_s <= m.time_boot_ms / 1000.0 <= t1_boot_s:
            est.append((m._timestamp, m.time_boot_ms / 1000.0, m.x, m.y, m.vx, m.vy))
    span_s = est[-1][1] - est[0][1]
    vs_position, vs_truth = [], []
    for axis in (0, 1):
        mean_v = sum(e[4 + axis] for e in est) / len(est)
        vs_position.append((mean_v - (est[-1][2 + axis] - est[0][2 + axis]) / span_s) * 1e3)
        t_true = [s[0] for s in true]
        v_true = [_interp(t_true, [s[1 + axis] for s in true], e[0]) for e in est]
        vs_truth.append((mean_v - sum(v_true) / len(v_true)) * 1e3)
    return vs_position, vs_truth


def _interp(ts: list, ys: list, t: float) -> float:
    i = min(max(bisect.bisect_left(ts, t), 1), len(ts) - 1)
    w = (t - ts[i - 1]) / (ts[i] - ts[i - 1])
    return ys[i - 1] + w * (ys[i] - ys[i - 1])


def test_the_presets_velocity_bias_is_the_recorded_one():
    """ArduPilot SITL's recorded figure-eight (t >= 10 s: boot clock 60.64 to 90.64 s): its velocity
    estimate is off from its own position's derivative by the preset's bias (how it was fitted),
    and off from the true velocity by about as much, so the bias is the estimate's, not motion."""
    tlog = ROOT / "tests" / "data" / "ardupilot-sitl" / "runner-figure-eight" / "second-link.tlog"
    (n_pos, e_pos), (n_true, e_true) = _mean_velocity_bias_ned_mm_s(tlog, 60.644, 90.644)
    bias_enu = _vehicle(ARDUPILOT, PREDICTED).estimate_velocity_bias_enu_m_s
    assert (e_pos, n_pos) == (pytest.approx(bias_enu[0] * 1e3, abs=1.0), pytest.approx(bias_enu[1] * 1e3, abs=1.0))
    assert (e_true, n_true) == (pytest.approx(e_pos, abs=2.0), pytest.approx(n_pos, abs=2.0))
