"""offboard.link.setpoint.setpoint_from_command's arithmetic (with offboard.conversions.frames' quaternion and
offboard.conversions.thrust_model's normalisation), operation for operation: the quaternion, the FRD body rate
and the normalised thrust, and whether every check the reference makes passes (where one does not,
offboard.kernel.law asks the reference itself, which raises its own words)."""

from __future__ import annotations

import math

from offboard.kernel.jit import entry_kernel, kernel
from offboard.kernel.linalg import swap_frames
from offboard.kernel.pymath import py_max, py_min


@kernel
def quat_wxyz_from_matrix(R):
    """offboard.conversions.frames.quat_wxyz_from_matrix (Shepperd's method, w >= 0)."""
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


@entry_kernel
def setpoint_of(thrust_n: float, R, rate_flu, newtons_per_unit: float, lo: float, hi: float, cos_limit: float,
                tolerance: float):  # fmt: skip
    """(every check passed, q w x y z, rate FRD 3, thrust norm): setpoint_from_command with
    with_rates, cos_limit = cos(max_tilt) - 1e-9 (-inf: no limit), tolerance the unit
    quaternion's."""
    ok = math.isfinite(thrust_n)
    for v in R:
        ok = ok and math.isfinite(v)
    ok = ok and not R[8] < cos_limit
    q = quat_wxyz_from_matrix(swap_frames(R))
    rate = (rate_flu[0], -rate_flu[1], -rate_flu[2])
    thrust = lo if not math.isfinite(thrust_n) else py_min(hi, py_max(lo, thrust_n / newtons_per_unit))
    for v in (q[0], q[1], q[2], q[3], thrust, rate[0], rate[1], rate[2]):
        ok = ok and math.isfinite(v)
    sq = 0.0
    for c in q:
        sq += c * c
    ok = ok and not abs(math.sqrt(sq) - 1.0) > tolerance and 0.0 <= thrust <= 1.0
    return ok, q[0], q[1], q[2], q[3], rate[0], rate[1], rate[2], thrust
