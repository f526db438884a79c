"""The simulated vehicle that imitates a real one: the identified inner loop instead of the paper's
attitude law (sim/inner_loop_model.py) and the estimate's error (sim/estimate_error.py)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard import config as config_mod
from offboard.control.types import AttitudeThrustCommand
from offboard.frames import R_enu_from_flu_of, R_ned_from_frd_of, euler_zyx_from_matrix, matrix_from_euler_zyx
from offboard.link.modes import Px4MainMode
from sim.dynamics import PlantState
from sim.estimate_error import EstimateError, EstimateErrorParams
from sim.inner_loop_model import AxisModel, InnerLoopModel, InnerLoopModelParams
from sim.testing import VehicleThread, command_ack, q_of_euler_ned, set_attitude_target, wait_heartbeat
from sim.vehicle import Vehicle, VehicleOptions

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


def test_the_default_configs_keep_the_papers_law_and_the_true_estimate():
    for path in (PX4, ARDUPILOT, ROOT / "configs" / "paper.toml"):
        v = _vehicle(path, None)
        assert v.airframe.inner_model is None and v.estimate_error is None
    v = _vehicle(PX4, PREDICTED)
    assert v.airframe.inner_model is not None and v.estimate_error is not None
    assert _vehicle(PX4, PREDICTED, {"inner_loop": "paper"}).airframe.inner_model is None
    assert _vehicle(PX4, None, {"inner_loop": "identified"}).airframe.inner_model is not None  # the table's defaults


def test_prediction_keys_are_range_checked():
    for key, bad in (("estimate_seed", 1.5), ("estimate_seed", -1), ("estimate_lag_s", -0.1), ("inner_loop", "fast")):
        with pytest.raises(config_mod.ConfigError, match=f"vehicle.{key}"):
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
