"""The simulated vehicle's hover-thrust parameter and its LAND descent, as a client sees them.

A MAVSDK-style client reads MPC_THR_HOVER (ArduPilot: MOT_THST_HOVER) and trusts it as the thrust
that holds altitude: commanded open loop in OFFBOARD (GUIDED with GUID_OPTIONS = 8), level, it must
hold the vertical speed at ~0. LAND descends as the real autopilot's rule says (PX4:
FlightTaskAuto::_prepareLandSetpoints; ArduCopter: Mode::land_run_vertical_control); the expected
times are computed here from the rules in closed form, in simulated time (LOCAL_POSITION_NED's
time_boot_ms), and the rules' parameters are set over MAVLink to show they are read live.
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import loading as config
from offboard.config.plant_params import SinusoidalDisturbance
from offboard.link.modes import CopterMode, Px4MainMode
from sim.testing import VehicleThread, command_ack, set_attitude_target, wait_heartbeat, wait_msg

pytestmark = pytest.mark.timeout(60)

CUSTOM = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
LPN = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
SIH = "configs/px4-sih.toml"


# ---- helpers ------------------------------------------------------------------------------------
def read_param(c, name: str) -> float:
    c.mav.param_request_read_send(1, 1, name.encode(), -1)
    pv = wait_msg(c, "PARAM_VALUE", 3.0, lambda m: m.param_id == name)
    assert pv is not None, f"no PARAM_VALUE for {name}"
    return float(pv.param_value)


def set_param(c, name: str, value: float, param_type: int = mav.MAV_PARAM_TYPE_REAL32, bytewise: bool = False):
    wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if bytewise else float(value)
    c.mav.param_set_send(1, 1, name.encode(), wire, param_type)
    pv = wait_msg(c, "PARAM_VALUE", 3.0, lambda m: m.param_id == name)
    assert pv is not None and pv.param_value == pytest.approx(wire), f"{name} not set"


def without_vertical_wind(cfg):
    """The config with the z component of the force disturbance removed: the disturbance is wind,
    not the vehicle, and an open-loop hover check must see the vehicle alone."""
    d = cfg.plant.force_disturbance_n
    no_z = SinusoidalDisturbance(
        (d.bias[0], d.bias[1], 0.0), (d.amplitude[0], d.amplitude[1], 0.0), d.omega_rad_s, d.phase_rad
    )
    return cfg.with_plant(force_disturbance_n=no_z)


def vehicle(personality: str, cfg=None, **kw) -> VehicleThread:
    vt = VehicleThread(personality, **kw)
    if cfg is not None:
        vt.cfg = replace(
            cfg, tables={**cfg.tables, "vehicle": {**cfg.tables["vehicle"], **(kw.get("vehicle_keys") or {})}}
        )
    return vt


def lockstep_steps(c, n: int, thrust: float) -> list:
    """n lockstep periods, each one level SET_ATTITUDE_TARGET answered by that period's
    LOCAL_POSITION_NED (streamed at 100 Hz = every period); returns those messages."""
    out = []
    for _ in range(n):
        set_attitude_target(c, thrust=thrust)
        m = wait_msg(c, "LOCAL_POSITION_NED", 2.0)
        assert m is not None, "no telemetry after a lockstep setpoint"
        out.append(m)
    return out


def stream_local_position_100hz(c) -> None:
    ack = command_ack(c, mav.MAV_CMD_SET_MESSAGE_INTERVAL, LPN, 10_000)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED


def assert_holds_altitude(samples: list) -> None:
    """Over the last 3 s of open-loop flight the vertical speed stays ~0 and the height with it
    (a thrust error of 1 % of the weight would give 0.1 m/s^2, 0.3 m/s after 3 s)."""
    vz = [m.vz for m in samples]
    assert max(abs(v) for v in vz) < 0.02, f"vertical speed reached {max(vz, key=abs):+.3f} m/s"
    assert abs(samples[-1].z - samples[0].z) < 0.03


# ---- the hover thrust parameter -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("cfg_path", "true_hover"),
    [(None, 1.6 * 9.8 / 39.2), (SIH, 1.0 * 9.80665 / 20.0)],
    ids=["paper-1.6kg", "px4-sih-1kg"],
)
def test_px4_mpc_thr_hover_is_the_thrust_that_holds_altitude_open_loop(cfg_path, true_hover):
    cfg = without_vertical_wind(config.load(cfg_path, "figure-eight") if cfg_path else config.load())  # plain
    with vehicle("px4", cfg, spawn="hover", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        hover = read_param(c, "MPC_THR_HOVER")
        stream_local_position_100hz(c)
        lockstep_steps(c, 2, hover)
        assert command_ack(c, mav.MAV_CMD_DO_SET_MODE, CUSTOM, Px4MainMode.OFFBOARD, 0).result == 0
        lockstep_steps(c, 50, hover)  # the hand-over from Hold's attitude to level
        assert_holds_altitude(lockstep_steps(c, 300, hover))
    assert hover == pytest.approx(true_hover, rel=1e-6)  # its true weight over its full-scale thrust


def test_ardupilot_mot_thst_hover_is_the_thrust_that_holds_altitude_open_loop():
    cfg = without_vertical_wind(config.load("configs/ardupilot-sitl.toml", "circle"))  # the exact vehicle
    with vehicle("ardupilot", cfg, spawn="hover", lockstep=True) as vt:
        c = vt.client
        wait_heartbeat(c)
        hover = read_param(c, "MOT_THST_HOVER")
        set_param(c, "GUID_OPTIONS", 8, mav.MAV_PARAM_TYPE_INT32)  # thrust is thrust, as the runner sets it
        stream_local_position_100hz(c)
        lockstep_steps(c, 50, hover)  # GUIDED flies it at once
        assert_holds_altitude(lockstep_steps(c, 300, hover))
    assert hover == pytest.approx(3.0 * 9.80665 / 81.7, rel=1e-6)  # 0.360: 3 kg against 81.7 N


# ---- LAND ---------------------------------------------------------------------------------------
def px4_rule_speed_m_s(h_m, alt1=10.0, alt2=5.0, land=0.7, vel_max_dn=1.5, auto_dn=1.5):
    """PX4's rule: MPC_LAND_SPEED below ALT2, MPC_Z_VEL_MAX_DN above ALT1, linear between,
    capped at MPC_Z_V_AUTO_DN."""
    if h_m <= alt2:
        return min(land, auto_dn)
    if h_m >= alt1:
        return min(vel_max_dn, auto_dn)
    return min(land + (h_m - alt2) / (alt1 - alt2) * (vel_max_dn - land), auto_dn)


def px4_rule_time_s(h0_m, alt1=10.0, alt2=5.0, land=0.7, high=1.5):
    """Time from h0 (above ALT1) to the ground by the rule: dh/dt = -v(h) integrated piece by piece
    (the linear piece gives a logarithm)."""
    k = (high - land) / (alt1 - alt2)
    return (h0_m - alt1) / high + math.log(high / land) / k + alt2 / land


def land_and_record(vt, start_land) -> tuple[float, list[tuple[float, float, float]]]:
    """Command LAND, then record (t from the command, height above home, descent speed) in
    simulated time until touchdown; returns (touchdown time, samples)."""
    c = vt.client
    stream_local_position_100hz(c)
    home_down_m = vt.vehicle.home.pos_ned_m[2]
    last_before = wait_msg(c, "LOCAL_POSITION_NED", 3.0)
    start_land(c)
    while True:  # the state at the last sample before the acknowledgement is where LAND starts
        m = wait_msg(c, ["LOCAL_POSITION_NED", "COMMAND_ACK"], 3.0)
        assert m is not None
        if m.get_type() == "COMMAND_ACK":
            assert m.result == mav.MAV_RESULT_ACCEPTED
            break
        last_before = m
    t0_ms = last_before.time_boot_ms
    samples = []
    while True:
        m = wait_msg(c, "LOCAL_POSITION_NED", 5.0)
        assert m is not None, "telemetry stopped before touchdown"
        t_s, h_m = (m.time_boot_ms - t0_ms) * 1e-3, home_down_m - m.z
        samples.append((t_s, h_m, m.vz))
        if h_m < 1e-3:
            return t_s, samples
        assert t_s < 200.0, "no touchdown"


def speed_at(samples, h_m: float) -> float:
    return min(samples, key=lambda s: abs(s[1] - h_m))[2]


def px4_land(c) -> None:
    c.mav.command_long_send(1, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)


def test_px4_land_from_75_m_takes_the_time_of_px4s_rule():
    # 10x real time, not 30x: at 30x a stall of a loaded host is seconds of flight, and this
    # clean-clone CI run once measured touchdown 1.2 s late (56.45 s) that way
    with vehicle("px4", spawn="hover", speed_up=10.0, vehicle_keys={"ground_below_hover_m": 75.0}) as vt:
        wait_heartbeat(vt.client)
        t_touch, samples = land_and_record(vt, px4_land)
    expected = px4_rule_time_s(75.0)  # 43.3 s at 1.5 m/s, 4.8 s slowing down, 7.1 s at 0.7 m/s
    assert expected == pytest.approx(55.24, abs=0.01)
    # within the time the vehicle's velocity loop (a 0.25 s lag) and a real PX4's jerk-limited
    # start (about 0.6 s to reach 1.5 m/s at MPC_JERK_AUTO 4) take; at 0.7 m/s all the way it was 107 s
    assert t_touch == pytest.approx(expected, abs=1.0)
    for h_m, tol in ((60.0, 0.03), (30.0, 0.03), (8.0, 0.05), (6.5, 0.05), (3.0, 0.04), (1.0, 0.04)):
        assert speed_at(samples, h_m) == pytest.approx(px4_rule_speed_m_s(h_m), abs=tol), f"at {h_m} m"


def test_px4_land_parameters_are_read_live():
    with vehicle("px4", spawn="hover", speed_up=10.0, vehicle_keys={"ground_below_hover_m": 8.0}) as vt:
        c = vt.client
        wait_heartbeat(c)
        for name, value in (("MPC_LAND_SPEED", 0.8), ("MPC_LAND_ALT1", 4.0), ("MPC_LAND_ALT2", 3.0)):
            set_param(c, name, value)
        set_param(c, "MPC_Z_V_AUTO_DN", 1.3)  # caps the 1.5 of MPC_Z_VEL_MAX_DN above ALT1
        t_touch, samples = land_and_record(vt, px4_land)
    rule = {"alt1": 4.0, "alt2": 3.0, "land": 0.8, "auto_dn": 1.3}
    assert speed_at(samples, 6.0) == pytest.approx(px4_rule_speed_m_s(6.0, **rule), abs=0.03)  # 1.3
    assert speed_at(samples, 1.5) == pytest.approx(px4_rule_speed_m_s(1.5, **rule), abs=0.03)  # 0.8
    assert t_touch == pytest.approx(px4_rule_time_s(8.0, 4.0, 3.0, 0.8, 1.3), abs=0.6)


def ardupilot_rule_time_s(h0_m, alt_low=10.0, slow=0.5, fast=1.5, p=1.0, a=1.0):
    """ArduCopter's LAND from h0 (m, m/s, 1/s, m/s^2: LAND_ALT_LOW, LAND_SPEED, WPNAV_SPEED_DN,
    PSC_POSZ_P, WPNAV_ACCEL_Z): the sqrt controller's output v(e) at e above LAND_ALT_LOW is p e up
    to e = a / p^2 and sqrt(2 a (e - a / 2p^2)) beyond, held within [slow, fast]. Valid for
    slow < a / p < fast: fast until v(e) = fast, the square-root piece (fast - a / p) / a, the
    linear piece ln(a / (p slow)) / p, then slow to the ground."""
    e_fast = fast**2 / (2 * a) + a / (2 * p * p)
    e_slow = slow / p
    return (
        (h0_m - alt_low - e_fast) / fast + (fast - a / p) / a + math.log(a / (p * slow)) / p + (alt_low + e_slow) / slow
    )


def ardupilot_land(c) -> None:
    c.mav.set_mode_send(1, CUSTOM, int(CopterMode.LAND))


def test_ardupilot_land_from_30_m_takes_the_time_of_arducopters_rule():
    with vehicle("ardupilot", spawn="hover", speed_up=30.0, vehicle_keys={"ground_below_hover_m": 30.0}) as vt:
        wait_heartbeat(vt.client)
        t_touch, samples = land_and_record(vt, ardupilot_land)
    expected = ardupilot_rule_time_s(30.0)  # 12.25 s at 1.5 m/s, 1.2 s slowing down, 21 s at 0.5 m/s
    assert expected == pytest.approx(34.44, abs=0.01)
    assert t_touch == pytest.approx(expected, abs=1.0)  # at LAND_SPEED all the way it was 60 s
    assert speed_at(samples, 20.0) == pytest.approx(1.5, abs=0.03)
    assert speed_at(samples, 5.0) == pytest.approx(0.5, abs=0.03)


def test_ardupilot_land_speed_high_and_land_speed_are_read_live():
    with vehicle("ardupilot", spawn="hover", speed_up=30.0, vehicle_keys={"ground_below_hover_m": 20.0}) as vt:
        c = vt.client
        wait_heartbeat(c)
        set_param(c, "LAND_SPEED_HIGH", 100, mav.MAV_PARAM_TYPE_INT16)
        set_param(c, "LAND_SPEED", 30, mav.MAV_PARAM_TYPE_INT16)
        t_touch, samples = land_and_record(vt, ardupilot_land)
    assert speed_at(samples, 15.0) == pytest.approx(1.0, abs=0.03)
    assert speed_at(samples, 5.0) == pytest.approx(0.3, abs=0.03)
    assert t_touch == pytest.approx(ardupilot_rule_time_s(20.0, slow=0.3, fast=1.0), abs=1.0)


# ---- the rules themselves ------------------------------------------------------------------------
def test_px4_rule_edges_interpolation_cap_and_alt1_below_alt2():
    from sim.personality_px4 import land_descent_speed_m_s as px4

    assert px4(75.0, 10.0, 5.0, 0.7, 1.5, 1.5) == 1.5
    assert px4(7.5, 10.0, 5.0, 0.7, 1.5, 1.5) == pytest.approx(1.1)  # half way between ALT2 and ALT1
    assert px4(5.0, 10.0, 5.0, 0.7, 1.5, 1.5) == 0.7 and px4(-0.2, 10.0, 5.0, 0.7, 1.5, 1.5) == 0.7
    assert px4(75.0, 10.0, 5.0, 0.7, 3.0, 1.5) == 1.5  # MPC_Z_V_AUTO_DN caps MPC_Z_VEL_MAX_DN
    assert px4(75.0, 10.0, 5.0, 0.7, 1.5, 3.0) == 1.5  # and not the other way round
    assert px4(4.0, 2.0, 5.0, 0.7, 1.5, 1.5) == 0.7 and px4(5.1, 2.0, 5.0, 0.7, 1.5, 1.5) == 1.5  # ALT1 -> ALT2


def test_ardupilot_rule_sqrt_controller_pieces_and_limits():
    from sim.personality_ardupilot import land_descent_speed_cm_s as ap
    from sim.personality_ardupilot import sqrt_controller

    assert sqrt_controller(50.0, 1.0, 100.0) == 50.0  # linear within a / p^2 = 100
    assert sqrt_controller(-162.5, 1.0, 100.0) == pytest.approx(-150.0)  # sqrt(2 a (e - 50))
    assert sqrt_controller(-30.0, 0.0, 100.0) == pytest.approx(-math.sqrt(6000.0))
    assert ap(3000.0, 1000.0, 50.0, 0.0, 150.0, 1.0, 100.0) == 150.0  # WPNAV_SPEED_DN high up
    assert ap(1080.0, 1000.0, 50.0, 0.0, 150.0, 1.0, 100.0) == pytest.approx(80.0)  # linear piece
    assert ap(500.0, 1000.0, 50.0, 0.0, 150.0, 1.0, 100.0) == 50.0  # LAND_SPEED below LAND_ALT_LOW
    assert ap(3000.0, 1000.0, 50.0, 90.0, 150.0, 1.0, 100.0) == 90.0  # LAND_SPEED_HIGH
    assert ap(3000.0, 1000.0, 50.0, 30.0, 150.0, 1.0, 100.0) == 50.0  # never slower than LAND_SPEED
    # LAND_ALT_LOW counts as at least 1 m: 80 cm above it, not 130 cm above 50 cm (126 cm/s)
    assert ap(180.0, 50.0, 50.0, 0.0, 150.0, 1.0, 100.0) == pytest.approx(80.0)
