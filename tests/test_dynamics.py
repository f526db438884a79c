"""The plant: the fast RK4 agrees with the plain one, fourth order, R stays a rotation, and the
basic physics (hover, free fall, disturbances) is right."""

import math
import random

import pytest

from offboard.config.plant_params import PlantParams, SinusoidalDisturbance
from offboard.control.linalg import IDENTITY3, mat_T_mul
from offboard.conversions.frames import matrix_from_euler_zyx
from sim.dynamics import (
    PlantState,
    f,
    pack,
    rk4_reference,
    rk4_step,
    unpack,
)

PAPER_PLANT = PlantParams(
    1.6,
    (0.0048, 0.008, 0.008),
    (0.0005,) * 3,
    9.8,
    SinusoidalDisturbance((0.16,) * 3, (0.08,) * 3, 1.0),
    SinusoidalDisturbance((0.001,) * 3, (0.0005,) * 3, 1.0),
)


def random_state(rng):
    R = matrix_from_euler_zyx(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 3))
    return (*[rng.uniform(-2, 2) for _ in range(6)], *R, *[rng.uniform(-3, 3) for _ in range(3)])


def test_fast_rk4_agrees_with_the_reference_rk4():
    rng = random.Random(7)
    for _ in range(200):
        x = random_state(rng)
        u = (rng.uniform(0, 30), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1))
        t = rng.uniform(0, 50)
        plant = (
            PAPER_PLANT
            if rng.random() < 0.5
            else PlantParams(
                force_disturbance_n=SinusoidalDisturbance((0.1, 0.2, 0.3), (0.1, 0.0, 0.2), 2.0, 0.5),
                torque_disturbance_n_m=SinusoidalDisturbance((0.01, 0.0, 0.0), (0.0, 0.02, 0.0), 0.7, 0.1),
            )
        )
        a, b = rk4_step(t, x, u, 0.001, plant), rk4_reference(t, x, u, 0.001, plant)
        assert a == pytest.approx(b, rel=1e-12, abs=1e-14)


def test_rk4_is_fourth_order():
    rng = random.Random(3)
    x0, u = random_state(rng), (20.0, 0.01, -0.02, 0.005)

    def integrate(h, T=0.2):
        x = x0
        for k in range(int(round(T / h))):
            x = rk4_reference(k * h, x, u, h, PAPER_PLANT)
        return x

    exact = integrate(1e-4)
    e1 = max(abs(a - b) for a, b in zip(integrate(0.02), exact))
    e2 = max(abs(a - b) for a, b in zip(integrate(0.01), exact))
    assert 12 < e1 / e2 < 20  # 2^4 = 16


def test_rotation_stays_orthonormal_over_a_long_spin():
    x = pack(PlantState(rate_flu_rad_s=(3.0, -2.0, 5.0)))
    plant = PlantParams()
    for k in range(20000):
        x = rk4_step(k * 0.001, x, (0.0, 0.0, 0.0, 0.0), 0.001, plant)
    R = x[6:15]
    assert mat_T_mul(R, R) == pytest.approx(IDENTITY3, abs=1e-12)


def test_hover_thrust_holds_and_free_fall_falls():
    plant = PlantParams(mass_kg=1.6, drag_kg_s=(0.0, 0.0, 0.0))
    x = pack(PlantState())
    hover = (1.6 * 9.8, 0.0, 0.0, 0.0)
    for k in range(1000):
        x = rk4_step(k * 0.001, x, hover, 0.001, plant)
    assert unpack(x).pos_enu_m == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    x = pack(PlantState())
    for k in range(1000):
        x = rk4_step(k * 0.001, x, (0.0, 0.0, 0.0, 0.0), 0.001, plant)
    assert unpack(x).pos_enu_m[2] == pytest.approx(-0.5 * 9.8, rel=1e-9)


def test_disturbances_enter_as_force_over_true_mass_and_torque_over_inertia():
    dx = f(0.0, pack(PlantState()), (0.0, 0.0, 0.0, 0.0), PAPER_PLANT)
    assert dx[3:6] == pytest.approx((0.1, 0.1, 0.1 - 9.8))  # 0.16 N / 1.6 kg
    assert dx[15:18] == pytest.approx((0.001 / 0.0048, 0.001 / 0.008, 0.001 / 0.008))
    dx = f(math.pi / 2, pack(PlantState()), (0.0, 0.0, 0.0, 0.0), PAPER_PLANT)
    assert dx[3] == pytest.approx(0.24 / 1.6)


def test_drag_opposes_velocity():
    plant = PlantParams(drag_kg_s=(0.5, 0.5, 0.5))
    dx = f(0.0, pack(PlantState(vel_enu_m_s=(2.0, -1.0, 0.0))), (1.6 * 9.8, 0, 0, 0), plant)
    assert dx[3] == pytest.approx(-0.5 * 2.0 / 1.6)
    assert dx[4] == pytest.approx(0.5 / 1.6)


def test_airframe_renormalising_every_tenth_step_keeps_R_a_rotation():
    from offboard.control.attitude import AttitudeParams
    from offboard.control.types import AttitudeThrustCommand
    from sim.airframe import Airframe, AirframeRates

    af = Airframe(
        PAPER_PLANT,
        AttitudeParams(k3=(1.0, 1.0, 1.0), k4=(0.05, 0.05, 0.05)),
        AirframeRates(1000.0, 1000.0),
        PlantState(rate_flu_rad_s=(2.0, -1.0, 3.0)),
    )
    cmd = AttitudeThrustCommand(15.0, matrix_from_euler_zyx(0.3, -0.2, 1.0))
    for _ in range(20003):  # not a multiple of ten: checked between renormalisations too
        af.inner_step(cmd)
    R = af.x[6:15]
    assert mat_T_mul(R, R) == pytest.approx(IDENTITY3, abs=1e-11)
