"""ENU/FLU <-> NED/FRD and quaternion round trips, with the yaw pitfalls spelled out."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offboard.control.linalg import mat_T_mul, mat_vec
from offboard.conversions import frames

angle = st.floats(min_value=-3.1, max_value=3.1)
vec = st.tuples(*[st.floats(-100, 100)] * 3)


@st.composite
def rotations(draw):
    return frames.matrix_from_euler_zyx(draw(angle), draw(st.floats(-1.5, 1.5)), draw(angle))


@given(vec)
def test_world_and_body_vector_round_trips(v):
    assert frames.enu_from_ned(frames.ned_from_enu(v)) == pytest.approx(v)
    assert frames.flu_from_frd(frames.frd_from_flu(v)) == pytest.approx(v)


def test_world_axes_map_as_named():
    assert frames.ned_from_enu((1.0, 0.0, 0.0)) == (0.0, 1.0, -0.0)  # east -> NED y
    assert frames.ned_from_enu((0.0, 1.0, 0.0)) == (1.0, 0.0, -0.0)  # north -> NED x
    assert frames.ned_from_enu((0.0, 0.0, 1.0)) == (0.0, 0.0, -1.0)  # up -> NED -z


@settings(max_examples=300, deadline=None)
@given(rotations(), vec)
def test_attitude_conversion_describes_the_same_physical_rotation(R_enu_flu, v_flu):
    R_ned_frd = frames.R_ned_from_frd_of(R_enu_flu)
    # a body vector mapped to the world must agree in both conventions
    via_enu = frames.ned_from_enu(mat_vec(R_enu_flu, v_flu))
    via_ned = mat_vec(R_ned_frd, frames.frd_from_flu(v_flu))
    assert via_ned == pytest.approx(via_enu, abs=1e-9)
    assert frames.R_enu_from_flu_of(R_ned_frd) == pytest.approx(R_enu_flu, abs=1e-12)
    assert mat_T_mul(R_ned_frd, R_ned_frd) == pytest.approx((1, 0, 0, 0, 1, 0, 0, 0, 1), abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(rotations())
def test_quaternion_round_trip_and_sign_flip(R):
    q = frames.quat_wxyz_from_matrix(R)
    assert sum(c * c for c in q) == pytest.approx(1.0)
    assert q[0] >= 0.0
    assert frames.matrix_from_quat_wxyz(q) == pytest.approx(R, abs=1e-9)
    assert frames.matrix_from_quat_wxyz(tuple(-c for c in q)) == pytest.approx(R, abs=1e-9)


@pytest.mark.parametrize("yaw_enu_deg, yaw_ned_deg", [(90, 0), (0, 90), (180, -90), (-90, 180), (45, 45), (135, -45)])
def test_yaw_conventions(yaw_enu_deg, yaw_ned_deg):
    """ENU yaw from east counter-clockwise, NED yaw from north clockwise: the 90/180 degree trap."""
    got = math.degrees(frames.yaw_ned_from_enu(math.radians(yaw_enu_deg)))
    assert math.remainder(got - yaw_ned_deg, 360) == pytest.approx(0, abs=1e-9)
    R_enu = frames.matrix_from_euler_zyx(0.0, 0.0, math.radians(yaw_enu_deg))
    R_ned = frames.R_ned_from_frd_of(R_enu)
    assert math.remainder(math.degrees(frames.yaw_of_matrix(R_ned)) - yaw_ned_deg, 360) == pytest.approx(0, abs=1e-9)
    back = frames.yaw_enu_from_ned(math.radians(yaw_ned_deg))
    assert math.remainder(back - math.radians(yaw_enu_deg), 2 * math.pi) == pytest.approx(0, abs=1e-12)


def test_level_vehicle_facing_north_is_the_identity_in_ned():
    R_enu = frames.matrix_from_euler_zyx(0.0, 0.0, math.pi / 2)  # nose north in ENU
    q = frames.quat_wxyz_from_matrix(frames.R_ned_from_frd_of(R_enu))
    assert q == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-12)


def test_roll_keeps_its_sign_pitch_flips_between_frd_and_flu():
    # FRD roll +10 deg (right wing down) about the forward axis, facing north: the same rotation
    # about the same forward axis is +10 deg in FLU too (left wing up)
    R_ned = frames.matrix_from_euler_zyx(math.radians(10), 0.0, 0.0)
    R_enu = frames.R_enu_from_flu_of(R_ned)
    roll_flu, pitch_flu, _ = frames.euler_zyx_from_matrix(R_enu)
    assert roll_flu == pytest.approx(math.radians(10))
    # nose up is positive pitch in FRD and negative in FLU
    _, pitch_flu, _ = frames.euler_zyx_from_matrix(
        frames.R_enu_from_flu_of(frames.matrix_from_euler_zyx(0.0, math.radians(5), 0.0))
    )
    assert pitch_flu == pytest.approx(math.radians(-5))
    # the thrust axis (body up) tilts toward the right wing: east, when facing north
    b3_enu = (R_enu[2], R_enu[5], R_enu[8])
    assert b3_enu[0] > 0


def test_quaternion_norm_error():
    assert frames.quat_norm_error((1.0, 0.0, 0.0, 0.0)) == 0.0
    assert frames.quat_norm_error((0.9, 0.0, 0.0, 0.0)) == pytest.approx(0.1)
    with pytest.raises(ValueError):
        frames.matrix_from_quat_wxyz((0.0, 0.0, 0.0, 0.0))


def test_geodetic_from_ned_moves_north_and_east_by_the_right_angles():
    lat, lon, alt = frames.geodetic_from_ned((111.32, 0.0, -10.0), 47.0, 8.0, 400.0)
    assert lat - 47.0 == pytest.approx(math.degrees(111.32 / frames.EARTH_RADIUS_M))
    assert lon == 8.0 and alt == pytest.approx(410.0)
    _, lon, _ = frames.geodetic_from_ned((0.0, 100.0, 0.0), 60.0, 8.0, 0.0)
    assert (lon - 8.0) == pytest.approx(math.degrees(100.0 / (frames.EARTH_RADIUS_M * 0.5)))


@pytest.mark.parametrize(
    "pos_ned_m, origin",
    [
        ((3.2, -1.5, -2.0), (47.3977429, 8.5455932, 488.921)),  # PX4 SIH's default home
        ((-250.0, 410.0, 12.5), (-35.363261, 149.1652299, 584.09)),  # ArduPilot SITL's
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ],
)
def test_ned_from_geodetic_inverts_geodetic_from_ned(pos_ned_m, origin):
    lat, lon, alt = frames.geodetic_from_ned(pos_ned_m, *origin)
    back = frames.ned_from_geodetic(lat, lon, alt, *origin)
    assert back == pytest.approx(pos_ned_m, abs=1e-6)
    assert frames.geodetic_from_ned(back, *origin) == pytest.approx((lat, lon, alt), abs=1e-12)


def test_ned_from_geodetic_one_microdegree_of_latitude_is_11_cm_north():
    north, east, down = frames.ned_from_geodetic(47.000001, 8.0, 399.0, 47.0, 8.0, 400.0)
    assert north == pytest.approx(0.1113195, rel=1e-5) and east == 0.0 and down == pytest.approx(1.0)
