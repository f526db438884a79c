"""Thrust vector + yaw -> (U1, R_d): the tilt limit, the exact yaw, and agreement with the paper's
phi_d / theta_d formulas inside the tilt limit."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.control.linalg import columns, cross, dot, mat_T_mul, norm, normalize
from offboard.control.thrust_attitude import (
    ThrustLimits,
    attitude_thrust_from_force,
    limit_thrust_vector,
    paper_roll_pitch,
    rotation_from_thrust_and_yaw,
)
from offboard.conversions.frames import euler_zyx_from_matrix, yaw_of_matrix

LIMITS = ThrustLimits(math.radians(45.0), 0.5, 60.0)
angles = st.floats(min_value=-math.pi, max_value=math.pi)


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return (1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return (c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)


def mm(*ms):
    from offboard.control.linalg import mat_mul

    out = ms[0]
    for m in ms[1:]:
        out = mat_mul(out, m)
    return out


@st.composite
def thrust_inside_tilt(draw, max_tilt_deg=44.0):
    tilt = math.radians(draw(st.floats(0.0, max_tilt_deg)))
    az = draw(angles)
    mag = draw(st.floats(1.0, 40.0))
    return (mag * math.sin(tilt) * math.cos(az), mag * math.sin(tilt) * math.sin(az), mag * math.cos(tilt))


@settings(max_examples=300, deadline=None)
@given(thrust_inside_tilt(), angles)
def test_rotation_is_orthonormal_with_b3_along_thrust_and_exact_zyx_yaw(force, yaw):
    cmd, lim = attitude_thrust_from_force(force, yaw, 0.0, 0.0, LIMITS)
    R = cmd.R_enu_from_flu_d
    RtR = mat_T_mul(R, R)
    assert RtR == pytest.approx((1, 0, 0, 0, 1, 0, 0, 0, 1), abs=1e-12)
    b1, b2, b3 = columns(R)
    assert dot(cross(b1, b2), b3) == pytest.approx(1.0)  # right-handed
    assert b3 == pytest.approx(normalize(force), abs=1e-12)
    assert cmd.thrust_n == pytest.approx(norm(force))
    assert not lim.tilt_limited
    assert math.remainder(yaw_of_matrix(R) - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(st.floats(-100, 100), st.floats(-100, 100), st.floats(-50, 100))
def test_tilt_and_thrust_limits_always_hold(fx, fy, fz):
    lim = limit_thrust_vector((fx, fy, fz), LIMITS)
    f = lim.thrust_enu_n
    assert f[2] >= LIMITS.thrust_min_n - 1e-12
    tilt = math.atan2(math.hypot(f[0], f[1]), f[2])
    assert tilt <= LIMITS.max_tilt_rad + 1e-12
    assert norm(f) <= LIMITS.thrust_max_n + 1e-9
    # direction in the horizontal plane is kept
    if math.hypot(fx, fy) > 1e-6 and math.hypot(f[0], f[1]) > 1e-9:
        assert math.atan2(f[1], f[0]) == pytest.approx(math.atan2(fy, fx), abs=1e-9)


def test_tilt_limit_keeps_the_vertical_component():
    lim = limit_thrust_vector((30.0, 0.0, 10.0), LIMITS)
    assert lim.tilt_limited
    assert lim.thrust_enu_n == pytest.approx((10.0, 0.0, 10.0))


@settings(max_examples=300, deadline=None)
@given(thrust_inside_tilt(44.0), st.floats(-1.0, 1.0))
def test_paper_phi_theta_formulas_agree_inside_the_tilt_limit(force, yaw):
    """The paper's phi_d, theta_d are exact for the order Rz(psi) Rx(phi) Ry(theta): that rotation
    has the same thrust axis as ours; its heading differs from psi_d by O(tilt^2)."""
    phi, theta = paper_roll_pitch(force, yaw)
    R_paper = mm(rz(yaw), rx(phi), ry(theta))
    cmd, _ = attitude_thrust_from_force(force, yaw, 0.0, 0.0, LIMITS)
    assert columns(R_paper)[2] == pytest.approx(columns(cmd.R_enu_from_flu_d)[2], abs=1e-9)
    tilt = math.acos(normalize(force)[2])
    dyaw = math.remainder(yaw_of_matrix(R_paper) - yaw, 2 * math.pi)
    assert abs(dyaw) <= tilt * tilt + 1e-9


def test_projected_b1c_construction_has_a_tilt_squared_yaw_error_and_ours_has_none():
    """The common b1 = b1c projected normal to b3 gives a ZYX yaw that is not psi_d."""
    b3 = normalize((0.2, 0.15, 1.0))
    yaw = 0.4
    b1c = (math.cos(yaw), math.sin(yaw), 0.0)
    b2 = normalize(cross(b3, b1c))
    b1 = cross(b2, b3)
    from offboard.control.linalg import from_columns

    projected_yaw = yaw_of_matrix(from_columns(b1, b2, b3))
    assert abs(projected_yaw - yaw) > 1e-3
    assert yaw_of_matrix(rotation_from_thrust_and_yaw(b3, yaw)) == pytest.approx(yaw, abs=1e-12)


def test_yaw_rate_feed_forward_is_about_world_up_in_body_axes():
    cmd, _ = attitude_thrust_from_force((3.0, 0.0, 19.0), 0.3, 0.2, 0.05, LIMITS)
    from offboard.control.linalg import mat_vec

    assert mat_vec(cmd.R_enu_from_flu_d, cmd.rate_flu_rad_s_d) == pytest.approx((0.0, 0.0, 0.2))
    assert mat_vec(cmd.R_enu_from_flu_d, cmd.rate_dot_flu_rad_s2_d) == pytest.approx((0.0, 0.0, 0.05))
    roll, pitch, yaw = euler_zyx_from_matrix(cmd.R_enu_from_flu_d)
    assert pitch > 0  # thrust toward +x east needs nose down in FLU: positive pitch about +y (left)
