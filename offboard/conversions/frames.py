"""Every frame and attitude-representation conversion, in one place.

Frames
------
- Controller (the paper's): world ENU (x east, y north, z up), body FLU (x forward, y left, z up),
  thrust along +z body. `R_enu_from_flu` maps body FLU vectors into world ENU.
- MAVLink: world LOCAL_NED (x north, y east, z down), body FRD (x forward, y right, z down).
  `R_ned_from_frd` maps body FRD vectors into NED; MAVLink's attitude quaternion `q` is ordered
  [w, x, y, z] and describes the same rotation (it "rotates LOCAL_NED into body FRD" in MAVLink's
  words, i.e. it is the body attitude relative to NED).

Yaw: ENU yaw is measured from east counter-clockwise, NED yaw from north clockwise:
`yaw_ned = pi/2 - yaw_enu`.

Matrices are row-major 9-tuples (see `offboard.control.linalg`); quaternions are (w, x, y, z).
"""

from __future__ import annotations

import math

from offboard.control.linalg import Mat3, Vec3, mat_mul

# ENU <-> NED world swap: x<->y, z -> -z. It is its own inverse.
_T_NED_FROM_ENU: Mat3 = (0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
# FLU <-> FRD body flip: y -> -y, z -> -z. Its own inverse.
_T_FLU_FROM_FRD: Mat3 = (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def ned_from_enu(v_enu: Vec3) -> Vec3:
    """A world vector (position, velocity, acceleration) from ENU to NED."""
    return (v_enu[1], v_enu[0], -v_enu[2])


def enu_from_ned(v_ned: Vec3) -> Vec3:
    """A world vector from NED to ENU."""
    return (v_ned[1], v_ned[0], -v_ned[2])


def frd_from_flu(v_flu: Vec3) -> Vec3:
    """A body vector (angular rate, force, torque) from FLU to FRD."""
    return (v_flu[0], -v_flu[1], -v_flu[2])


def flu_from_frd(v_frd: Vec3) -> Vec3:
    """A body vector from FRD to FLU."""
    return (v_frd[0], -v_frd[1], -v_frd[2])


def R_ned_from_frd_of(R_enu_from_flu: Mat3) -> Mat3:
    """The same physical attitude expressed between NED and FRD."""
    return mat_mul(mat_mul(_T_NED_FROM_ENU, R_enu_from_flu), _T_FLU_FROM_FRD)


def R_enu_from_flu_of(R_ned_from_frd: Mat3) -> Mat3:
    """The same physical attitude expressed between ENU and FLU."""
    return mat_mul(mat_mul(_T_NED_FROM_ENU, R_ned_from_frd), _T_FLU_FROM_FRD)


def yaw_ned_from_enu(yaw_enu_rad: float) -> float:
    """Heading from east counter-clockwise (ENU) to heading from north clockwise (NED), wrapped."""
    return wrap_pi(0.5 * math.pi - yaw_enu_rad)


def yaw_enu_from_ned(yaw_ned_rad: float) -> float:
    """Heading from north clockwise (NED) to heading from east counter-clockwise (ENU), wrapped."""
    return wrap_pi(0.5 * math.pi - yaw_ned_rad)


def quat_wxyz_from_matrix(R: Mat3) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = R
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return (w / n, x / n, y / n, z / n)


def quat_norm_error(q_wxyz) -> float:
    """| |q| - 1 |: how far a quaternion is from unit length."""
    return abs(math.sqrt(sum(c * c for c in q_wxyz)) - 1.0)


def matrix_from_quat_wxyz(q_wxyz) -> Mat3:
    """Rotation matrix of a quaternion (w, x, y, z); q and -q give the same matrix.

    The quaternion is normalised first; callers that must reject non-unit input (ArduPilot does)
    check `quat_norm_error` before calling.
    """
    w, x, y, z = q_wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"quaternion {tuple(q_wxyz)} has no direction")
    w, x, y, z = w / n, x / n, y / n, z / n
    # fmt: off
    return (
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )
    # fmt: on


def matrix_from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Mat3:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the aerospace ZYX convention (in whatever world/body pair
    the caller means: ENU/FLU or NED/FRD)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    # fmt: off
    return (
        cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
        sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
        -sp, cp * sr, cp * cr,
    )
    # fmt: on


def euler_zyx_from_matrix(R: Mat3) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = math.asin(max(-1.0, min(1.0, -R[6])))
    roll = math.atan2(R[7], R[8])
    yaw = math.atan2(R[3], R[0])
    return roll, pitch, yaw


def yaw_of_matrix(R: Mat3) -> float:
    """ZYX yaw of R in rad (heading of the body x axis projected on the horizontal plane)."""
    return math.atan2(R[3], R[0])


EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial radius


def geodetic_from_ned(
    pos_ned_m: Vec3, origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float
) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a local NED position, on the flat-earth tangent plane at
    the origin: millimetre errors over the few hundred metres a local frame spans."""
    lat = origin_lat_deg + math.degrees(pos_ned_m[0] / EARTH_RADIUS_M)
    lon = origin_lon_deg + math.degrees(pos_ned_m[1] / (EARTH_RADIUS_M * math.cos(math.radians(origin_lat_deg))))
    return lat, lon, origin_alt_m - pos_ned_m[2]


def ned_from_geodetic(
    lat_deg: float, lon_deg: float, alt_m: float, origin_lat_deg: float, origin_lon_deg: float, origin_alt_m: float
) -> Vec3:
    """Local NED position (m) of a geodetic point (deg, deg, m AMSL) on the flat-earth tangent plane
    at the origin: the inverse of `geodetic_from_ned` (the same approximation, so a round trip is
    exact to rounding)."""
    north = math.radians(lat_deg - origin_lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - origin_lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(origin_lat_deg))
    return (north, east, origin_alt_m - alt_m)


def geodetic_from_local_ned(
    pos_ned_m: Vec3, ref_geodetic: tuple[float, float, float], ref_ned_m: Vec3
) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a local NED position, through a reference point known in
    both frames (HOME_POSITION's global / local pair: the vehicle's local origin itself is not
    sent); the flat-earth tangent plane at the reference, as `geodetic_from_ned`."""
    rel = (pos_ned_m[0] - ref_ned_m[0], pos_ned_m[1] - ref_ned_m[1], pos_ned_m[2] - ref_ned_m[2])
    return geodetic_from_ned(rel, *ref_geodetic)


def local_ned_from_geodetic(
    geodetic: tuple[float, float, float], ref_geodetic: tuple[float, float, float], ref_ned_m: Vec3
) -> Vec3:
    """Local NED position (m) of a geodetic point through a reference known in both frames: the
    inverse of `geodetic_from_local_ned`."""
    n, e, d = ned_from_geodetic(*geodetic, *ref_geodetic)
    return (ref_ned_m[0] + n, ref_ned_m[1] + e, ref_ned_m[2] + d)
