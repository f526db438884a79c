"""Scalar 3-vector and 3x3-matrix helpers on plain tuples.

Why not numpy here: the control laws and the plant run 50 000+ times per simulated 50 s flight,
and numpy's per-call overhead on 3-element arrays (about 1 us per operation) costs ~10x more than
plain float arithmetic. Vectors are 3-tuples of floats; matrices are 9-tuples in row-major order
(`M[3*i + j]` is row i, column j). Frame and unit are carried by the caller's names.
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]
Mat3 = tuple[float, float, float, float, float, float, float, float, float]

ZERO3: Vec3 = (0.0, 0.0, 0.0)
IDENTITY3: Mat3 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(k: float, a: Vec3) -> Vec3:
    return (k * a[0], k * a[1], k * a[2])


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def normalize(a: Vec3) -> Vec3:
    n = norm(a)
    if not n > 0.0:
        raise ValueError("cannot normalize a zero or non-finite vector")
    return (a[0] / n, a[1] / n, a[2] / n)


def is_finite(values) -> bool:
    """True when every float in `values` is finite (no NaN, no inf)."""
    return all(math.isfinite(v) for v in values)


def mat_vec(M: Mat3, v: Vec3) -> Vec3:
    """M @ v."""
    return (
        M[0] * v[0] + M[1] * v[1] + M[2] * v[2],
        M[3] * v[0] + M[4] * v[1] + M[5] * v[2],
        M[6] * v[0] + M[7] * v[1] + M[8] * v[2],
    )


def mat_T_vec(M: Mat3, v: Vec3) -> Vec3:
    """M^T @ v."""
    return (
        M[0] * v[0] + M[3] * v[1] + M[6] * v[2],
        M[1] * v[0] + M[4] * v[1] + M[7] * v[2],
        M[2] * v[0] + M[5] * v[1] + M[8] * v[2],
    )


def mat_mul(A: Mat3, B: Mat3) -> Mat3:
    """A @ B."""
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


def mat_T_mul(A: Mat3, B: Mat3) -> Mat3:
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


def transpose(M: Mat3) -> Mat3:
    return (M[0], M[3], M[6], M[1], M[4], M[7], M[2], M[5], M[8])


def trace(M: Mat3) -> float:
    return M[0] + M[4] + M[8]


def hat(v: Vec3) -> Mat3:
    """The skew-symmetric matrix v^x with hat(v) @ u == cross(v, u)."""
    return (0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0)


def vee(M: Mat3) -> Vec3:
    """Inverse of `hat` for a skew-symmetric matrix (uses the lower-triangle entries)."""
    return (M[7], M[2], M[3])


def columns(M: Mat3) -> tuple[Vec3, Vec3, Vec3]:
    return ((M[0], M[3], M[6]), (M[1], M[4], M[7]), (M[2], M[5], M[8]))


def from_columns(c1: Vec3, c2: Vec3, c3: Vec3) -> Mat3:
    return (c1[0], c2[0], c3[0], c1[1], c2[1], c3[1], c1[2], c2[2], c3[2])


def orthonormalize(M: Mat3) -> Mat3:
    """The rotation nearest to M for a matrix already close to one.

    One Newton step of the polar decomposition, R <- (R + R^-T)/2, approximated to first order as
    R <- R (3I - R^T R)/2; after an integrator step the drift is O(1e-12), so one step restores
    orthonormality to rounding.
    """
    E = mat_T_mul(M, M)
    # fmt: off
    K = (1.5 - 0.5 * E[0], -0.5 * E[1], -0.5 * E[2],
         -0.5 * E[3], 1.5 - 0.5 * E[4], -0.5 * E[5],
         -0.5 * E[6], -0.5 * E[7], 1.5 - 0.5 * E[8])
    # fmt: on
    return mat_mul(M, K)


def rodrigues(omega: Vec3, dt: float) -> Mat3:
    """exp(hat(omega) * dt): the rotation by |omega| dt about omega."""
    theta = norm(omega) * dt
    if theta < 1e-12:
        return add_mat(IDENTITY3, hat(scale(dt, omega)))
    a = math.sin(theta) / theta
    b = (1.0 - math.cos(theta)) / (theta * theta)
    W = hat(scale(dt, omega))
    W2 = mat_mul(W, W)
    return tuple(IDENTITY3[i] + a * W[i] + b * W2[i] for i in range(9))  # type: ignore[return-value]


def add_mat(A: Mat3, B: Mat3) -> Mat3:
    return tuple(A[i] + B[i] for i in range(9))  # type: ignore[return-value]
