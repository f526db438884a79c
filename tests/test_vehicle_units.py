"""Unit tests of the vehicle's pieces: ground contact, landed detection, the own-mode hold
controller, parameter encodings, stream scheduling, pacing, and frame handling of setpoints."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config import loading as config
from offboard.control.types import AttitudeThrustCommand, ReferenceSample
from offboard.conversions.frames import matrix_from_euler_zyx, quat_wxyz_from_matrix, yaw_ned_from_enu
from sim.airframe import Airframe, AirframeRates
from sim.clock import RealTimePacer
from sim.dynamics import PlantState, unpack
from sim.ground import Ground, GroundParams, LandDetector
from sim.hold_controller import HoldController, HoldGains
from sim.home import Home
from sim.params import IntEncoding, ParamSpec, ParamStore
from sim.setpoint import MAX_RATE_FRD_RAD_S, external_attitude, quat_unit_ok
from sim.streams import Snapshot, Streams


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def monotonic(self):
        return self.t


@pytest.fixture(scope="module")
def cfg():
    return config.load()


def test_ground_puts_a_falling_vehicle_back_level_and_still():
    g = Ground(GroundParams(0.0), 1.6, 9.8)
    R = matrix_from_euler_zyx(0.2, -0.1, 0.7)
    x = (1.0, 2.0, -0.01, 0.5, -0.5, -2.0, *R, 0.3, 0.2, 0.1)
    y, contact = g.constrain(x, thrust_n=5.0)
    assert contact and g.touchdowns == 1
    assert y[0:6] == (1.0, 2.0, 0.0, 0.0, 0.0, 0.0) and y[15:18] == (0.0, 0.0, 0.0)
    assert y[6:15] == pytest.approx(matrix_from_euler_zyx(0.0, 0.0, 0.7))  # level, heading kept
    # thrust above weight: not pressed down, attitude and upward speed left to the plant
    x2 = (0.0, 0.0, -0.001, 0.0, 0.0, 0.3, *R, 0.1, 0.0, 0.0)
    y2, contact2 = g.constrain(x2, thrust_n=30.0)
    assert contact2 and y2[2] == 0.0 and y2[5] == 0.3 and y2[6:18] == x2[6:18]
    # in the air: untouched
    x3 = (0.0, 0.0, 1.0, 0.0, 0.0, -1.0, *R, 0.0, 0.0, 0.0)
    assert g.constrain(x3, 0.0) == (x3, False)


def test_land_detector_needs_contact_for_landed_after_s():
    d = LandDetector(GroundParams(0.0, landed_after_s=0.5), landed=False)
    for _ in range(49):
        assert not d.update(True, True, 0.01)
    assert d.update(True, True, 0.01)
    assert not d.update(False, False, 0.01)


def test_airframe_with_ground_cannot_go_below_it(cfg):
    af = Airframe(cfg.plant, cfg.attitude, AirframeRates(1000.0, 1000.0), PlantState(pos_enu_m=(0.0, 0.0, 0.2)))
    g = Ground(GroundParams(0.0), cfg.plant.mass_kg, cfg.plant.gravity_m_s2)
    cmd = AttitudeThrustCommand(0.0, af.x[6:15])
    zmin = 1.0
    for _ in range(1000):
        af.inner_step(cmd)
        af.x, _ = g.constrain(af.x, cmd.thrust_n)
        zmin = min(zmin, af.x[2])
    assert zmin == 0.0 and af.x[5] == 0.0


def test_hold_controller_removes_the_bias_with_integral_action(cfg):
    """True mass, the paper's disturbance (0.16 N bias per axis + 0.08 sin t N): the integral
    cancels the bias, so the mean position over a period of the sinusoid is on target; what is
    left is the sinusoid through the loop, about 0.05 m/s^2 / |kp - w^2 + j w kd| ~ 2 cm."""
    af = Airframe(cfg.plant, cfg.attitude, AirframeRates(1000.0, 1000.0), PlantState())
    hold = HoldController(cfg.plant.mass_kg, cfg.plant.gravity_m_s2, HoldGains(), 39.2)
    ref = ReferenceSample((0.5, -0.3, 1.0), yaw_enu_rad=0.3)
    tail = []
    for k in range(4000):  # 40 s at 100 Hz
        cmd = hold.update(af.translational(), ref, 0.01)
        af.advance(cmd, 0.01)
        if k >= 4000 - 628:  # the last period of sin(t)
            tail.append(af.translational().pos_enu_m)
    mean = [sum(p[i] for p in tail) / len(tail) for i in range(3)]
    assert math.dist(mean, ref.pos_enu_m) < 0.005
    assert max(math.dist(p, ref.pos_enu_m) for p in tail) < 0.04
    assert hold.integral_m_s2[2] == pytest.approx(-0.1, abs=0.03)  # cancels 0.16 N / 1.6 kg upward


def test_vertical_thrust_holds_a_climb_rate_whatever_the_tilt(cfg):
    R = matrix_from_euler_zyx(0.3, 0.0, 0.0)
    af = Airframe(cfg.plant, cfg.attitude, AirframeRates(1000.0, 1000.0), PlantState(pos_enu_m=(0.0, 0.0, 5.0)))
    hold = HoldController(cfg.plant.mass_kg, cfg.plant.gravity_m_s2, HoldGains(), 39.2)
    for _ in range(500):
        x = af.x
        thrust = hold.vertical_thrust_n(x[5], 1.0, x[14], 0.01)
        af.advance(AttitudeThrustCommand(thrust, R), 0.01)
    assert af.x[5] == pytest.approx(1.0, abs=0.02)


def test_param_store_bytewise_and_c_cast_encodings():
    specs = (ParamSpec("A_FLOAT", 1.5, mav.MAV_PARAM_TYPE_REAL32), ParamSpec("B_INT", 7, mav.MAV_PARAM_TYPE_INT32))
    px4 = ParamStore(specs, IntEncoding.BYTEWISE)
    ap = ParamStore(specs, IntEncoding.C_CAST)
    assert px4.wire_value("A_FLOAT") == ap.wire_value("A_FLOAT") == 1.5
    assert struct.unpack("<i", struct.pack("<f", px4.wire_value("B_INT")))[0] == 7
    assert ap.wire_value("B_INT") == 7.0
    bits = struct.unpack("<f", struct.pack("<i", 12))[0]
    assert px4.decode_wire("B_INT", bits, mav.MAV_PARAM_TYPE_INT32) == 12
    assert ap.decode_wire("B_INT", 12.0, mav.MAV_PARAM_TYPE_INT32) == 12
    assert px4.set("B_INT", 3.6) == 4 and px4.get("B_INT") == 4
    with pytest.raises(ValueError):
        px4.set("A_FLOAT", math.inf)
    with pytest.raises(KeyError):
        px4.set("NOPE", 1)
    assert px4.name_at(1) == "B_INT" and px4.name_at(2) is None and px4.index_of("A_FLOAT") == 0


def test_streams_due_by_interval_without_bursts():
    s = Streams({30: 100.0, 32: 30.0})
    seen = {30: 0, 32: 0}
    for k in range(100):
        for mid in s.due(k * 10000):
            seen[mid] += 1
    assert seen[30] == 100 and seen[32] in (30, 31)
    s.set_interval_us(32, -1, 0)
    assert s.interval_us(32) == -1 and 32 not in s.due(10_000_000)
    s.set_interval_us(32, 0, 0)  # back to the default
    assert s.interval_us(32) == 33333
    # after a long gap, one message, not a burst
    assert s.due(50_000_000).count(30) == 1 and s.due(50_000_000) == []


def test_real_time_pacer_maps_sim_to_wall_and_reanchors_when_far_behind():
    clock = FakeClock()
    p = RealTimePacer(clock, speed_up=4.0, max_lag_s=0.25)
    p.anchor(10.0)
    assert not p.due(10.01)
    clock.t += 0.0025
    assert p.due(10.01)
    assert p.seconds_until(10.02) == pytest.approx(0.0025)
    clock.t += 5.0
    assert p.due(10.02) and p.reanchors == 1
    assert not p.due(10.03)
    with pytest.raises(ValueError):
        RealTimePacer(clock, 0.0)


def test_setpoint_frames_q_ned_frd_to_R_enu_flu_and_rates_frd_to_flu():
    yaw_enu = 0.4
    R_enu = matrix_from_euler_zyx(0.1, -0.2, yaw_enu)
    from offboard.conversions.frames import R_ned_from_frd_of

    q_ned = quat_wxyz_from_matrix(R_ned_from_frd_of(R_enu))
    R, rates = external_attitude(q_ned, (0.1, 0.2, 0.3), 0)
    assert pytest.approx(R_enu, abs=1e-12) == R
    assert rates == pytest.approx((0.1, -0.2, -0.3))
    R, rates = external_attitude(q_ned, (0.1, 0.2, 50.0), 2 | 128)
    assert R is None and rates == pytest.approx((0.1, 0.0, -MAX_RATE_FRD_RAD_S[2]))
    # the same attitude seen in telemetry: NED yaw is pi/2 - ENU yaw
    snap = Snapshot(unpack((0, 0, 0, 0, 0, 0, *R_enu, 0, 0, 0)), Home(47.0, 8.0, 400.0, (0, 0, 0)))
    assert snap.yaw_rad == pytest.approx(yaw_ned_from_enu(yaw_enu))
    assert quat_unit_ok(q_ned) and not quat_unit_ok((0.99, 0, 0, 0)) and not quat_unit_ok((math.nan, 0, 0, 0))


def test_snapshot_geodetic_and_body_velocity():
    home = Home(47.397742, 8.545594, 488.0, (0.0, 0.0, 5.0))
    R = matrix_from_euler_zyx(0.0, 0.0, math.pi / 2)  # ENU yaw 90 deg: nose north
    snap = Snapshot(unpack((1.0, 111.0, 2.0, 0.0, 3.0, 0.0, *R, 0.0, 0.0, 0.0)), home)
    assert snap.pos_ned_m == (111.0, 1.0, -2.0)
    assert snap.lat_deg == pytest.approx(47.397742 + math.degrees(111.0 / 6378137.0))
    assert snap.alt_m == pytest.approx(488.0 + 5.0 + 2.0)
    assert snap.vel_frd_m_s == pytest.approx((3.0, 0.0, 0.0), abs=1e-12)  # flying north, nose north
    assert snap.yaw_rad == pytest.approx(0.0, abs=1e-12)
