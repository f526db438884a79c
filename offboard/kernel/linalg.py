"""offboard.control.linalg and offboard.conversions.frames on 9-tuples, operation for operation."""

from __future__ import annotations

import math

from offboard.kernel.jit import kernel
from offboard.kernel.pymath import py_max, py_min


@kernel
def mat_mul(A, B):
    """A @ B (row-major 9-tuples)."""
    return (
        A[0] * B[0] + A[1] * B[3] + A[2] * B[6],
        A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
        A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
        A[3] * B[0] + A[4] * B[3] + A[5] * B[6],
        A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
        A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
        A[6] * B[0] + A[7] * B[3] + A[8] * B[6],
        A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
        A[6] * B[2] + A[7] * B[5] + A[8] * B[8],
    )


@kernel
def mat_T_mul(A, B):
    """A^T @ B."""
    return (
        A[0] * B[0] + A[3] * B[3] + A[6] * B[6],
        A[0] * B[1] + A[3] * B[4] + A[6] * B[7],
        A[0] * B[2] + A[3] * B[5] + A[6] * B[8],
        A[1] * B[0] + A[4] * B[3] + A[7] * B[6],
        A[1] * B[1] + A[4] * B[4] + A[7] * B[7],
        A[1] * B[2] + A[4] * B[5] + A[7] * B[8],
        A[2] * B[0] + A[5] * B[3] + A[8] * B[6],
        A[2] * B[1] + A[5] * B[4] + A[8] * B[7],
        A[2] * B[2] + A[5] * B[5] + A[8] * B[8],
    )


_T_NED_FROM_ENU = (0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
_T_FLU_FROM_FRD = (1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0)


@kernel
def swap_frames(R):
    """offboard.conversions.frames.R_ned_from_frd_of, which is also R_enu_from_flu_of (the same products)."""
    return mat_mul(mat_mul(_T_NED_FROM_ENU, R), _T_FLU_FROM_FRD)


@kernel
def euler_zyx(R):
    """offboard.conversions.frames.euler_zyx_from_matrix: (roll, pitch, yaw)."""
    pitch = math.asin(py_max(-1.0, py_min(1.0, -R[6])))
    return math.atan2(R[7], R[8]), pitch, math.atan2(R[3], R[0])


@kernel
def matrix_from_euler_zyx(roll: float, pitch: float, yaw: float):
    """offboard.conversions.frames.matrix_from_euler_zyx."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
        sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
        -sp, cp * sr, cp * cr,
    )  # fmt: skip
