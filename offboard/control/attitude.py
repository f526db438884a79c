"""The inner adaptive attitude law on SO(3) (the paper's attitude controller, rotation matrices).

With R the attitude (body FLU to world ENU), R_d the desired one and R_e = R_d^T R:

    e_R = c(R_e) (R_e - R_e^T)^vee
          paper:   c = 1 / (2 (1 + tr R_e))        e_R = tan(theta/2)/2 n   (~ theta/4)
          sqrt:    c = 1 / (2 sqrt(1 + tr R_e))     e_R = sin(theta/2) n    (~ theta/2, the vector
                                                    part of the error quaternion)
    e_w = w - R^T R_d w_d
    tau = -K3 e_R - K4 e_w - r(eta_hat_a, e_w) - d_hat_a + w x J w
          + J (R^T R_d dot(w_d) - w x R^T R_d w_d)                        (erratum 3: "+ J(...)")
    dot(eta_hat_a) = lambda_a e_w o e_w / (|e_w| + sigma_a)

Erratum 3: differentiating e_w gives J dot(e_w) = -w x J w + tau + Delta_a
- J (R^T R_d dot(w_d) - w x R^T R_d w_d), so the feed-forward enters with a plus sign; the paper
prints a minus, which doubles the tracking error of any rate reference instead of cancelling it.

Both error forms are undefined at a 180-degree error (1 + tr R_e = 0); there the coefficient is
evaluated at a floor and `OutOfDomain` is flagged in the output, so the law never returns NaN.

Beyond the paper (off unless configured): an estimate d_hat_a of a constant torque disturbance
(N m, body FLU). With V = e_w'J e_w/2 + K3 Psi(R_e) + c_a e_R'J e_w + |d_tilde|^2/(2 gamma_a)
(the standard geometric-control Lyapunov function with cross term), the update

    dot(d_hat_a) = gamma_a (e_w + c_a e_R)

cancels the d_tilde cross terms, so a constant disturbance is removed exactly in steady state (the
e_R part gives integral action on the attitude error; e_w alone would only add stiffness). The
estimate is projected onto |d_hat_i| <= d_max.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from offboard.control.linalg import ZERO3, Mat3, Vec3, cross, mat_T_mul, mat_vec
from offboard.control.types import AttitudeThrustCommand, RobustForm, RotationalState


class AttitudeErrorForm(str, Enum):
    PAPER = "paper"  # 1 / (2 (1 + tr))
    SQRT = "sqrt"  # 1 / (2 sqrt(1 + tr))


@dataclass(frozen=True, slots=True)
class AttitudeParams:
    """Gains of the inner loop, body FLU.

    inertia_kg_m2: the controller's nominal diag(J). k3 (N m per unit e_R), k4 (N m s/rad).
    adapt_lambda, adapt_sigma (rad/s): the paper's bound-estimate law; lambda 0 turns it off.
    disturbance_gain (N m per rad s^-1 ... per second): gamma_a, 0 = off; disturbance_cross: c_a
    (1/s); disturbance_max_n_m: projection bound.
    """

    inertia_kg_m2: Vec3 = (0.006, 0.01, 0.01)
    k3: Vec3 = (0.2, 0.2, 4.0)
    k4: Vec3 = (1.0, 1.0, 10.0)
    adapt_lambda: float = 0.001
    adapt_sigma: float = 0.001
    error_form: AttitudeErrorForm = AttitudeErrorForm.PAPER
    robust_form: RobustForm = RobustForm.NORM
    disturbance_gain: Vec3 = (0.0, 0.0, 0.0)
    disturbance_cross: float = 0.0
    disturbance_max_n_m: float = 0.05


@dataclass(frozen=True, slots=True)
class AttitudeAdaptiveState:
    """eta_hat_a: bound estimate (N m, >= 0); torque_hat: torque-disturbance estimate (N m), FLU."""

    eta_hat_n_m: Vec3 = ZERO3
    torque_hat_n_m: Vec3 = ZERO3


@dataclass(frozen=True, slots=True)
class AttitudeLawOutput:
    torque_flu_n_m: Vec3
    adaptive: AttitudeAdaptiveState
    e_R: Vec3
    e_w_rad_s: Vec3
    out_of_domain: bool = False


_TRACE_FLOOR = 1e-6


def attitude_error(R: Mat3, R_d: Mat3, form: AttitudeErrorForm) -> tuple[Vec3, bool]:
    """(e_R, out_of_domain) for attitude R and desired R_d (both body FLU to world ENU)."""
    Re = mat_T_mul(R_d, R)
    s = 1.0 + Re[0] + Re[4] + Re[8]
    out_of_domain = not s > _TRACE_FLOOR
    if out_of_domain:
        s = _TRACE_FLOOR
    c = 1.0 / (2.0 * s) if form is AttitudeErrorForm.PAPER else 1.0 / (2.0 * math.sqrt(s))
    # (Re - Re^T)^vee
    return (c * (Re[7] - Re[5]), c * (Re[2] - Re[6]), c * (Re[3] - Re[1])), out_of_domain


def attitude_law(
    state: RotationalState,
    cmd: AttitudeThrustCommand,
    params: AttitudeParams,
    adaptive: AttitudeAdaptiveState,
    dt_s: float,
) -> AttitudeLawOutput:
    """One step of the inner law: torque (N m, FLU) and the adaptive states advanced by dt_s."""
    R, w = state.R_enu_from_flu, state.rate_flu_rad_s
    e_R, bad = attitude_error(R, cmd.R_enu_from_flu_d, params.error_form)
    Rt_Rd = mat_T_mul(R, cmd.R_enu_from_flu_d)
    wd_b = mat_vec(Rt_Rd, cmd.rate_flu_rad_s_d)
    wdd_b = mat_vec(Rt_Rd, cmd.rate_dot_flu_rad_s2_d)
    e_w = (w[0] - wd_b[0], w[1] - wd_b[1], w[2] - wd_b[2])
    J = params.inertia_kg_m2
    Jw = (J[0] * w[0], J[1] * w[1], J[2] * w[2])
    gyro = cross(w, Jw)
    w_x_wd = cross(w, wd_b)
    sigma = params.adapt_sigma
    if params.robust_form is RobustForm.NORM:
        d = math.sqrt(e_w[0] ** 2 + e_w[1] ** 2 + e_w[2] ** 2) + sigma
        denoms = (d, d, d)
    else:
        denoms = (abs(e_w[0]) + sigma, abs(e_w[1]) + sigma, abs(e_w[2]) + sigma)
    eta, dhat = adaptive.eta_hat_n_m, adaptive.torque_hat_n_m
    k3, k4 = params.k3, params.k4
    torque = tuple(
        -k3[i] * e_R[i] - k4[i] * e_w[i] - eta[i] * e_w[i] / denoms[i] - dhat[i]
        + gyro[i] + J[i] * (wdd_b[i] - w_x_wd[i])
        for i in range(3)
    )
    lam = params.adapt_lambda
    new_eta = tuple(eta[i] + dt_s * lam * e_w[i] * e_w[i] / denoms[i] for i in range(3))
    gam, c, lim = params.disturbance_gain, params.disturbance_cross, params.disturbance_max_n_m
    new_dhat = tuple(
        min(lim, max(-lim, dhat[i] + dt_s * gam[i] * (e_w[i] + c * e_R[i]))) for i in range(3)
    )
    return AttitudeLawOutput(
        torque, AttitudeAdaptiveState(new_eta, new_dhat), e_R, e_w, bad  # type: ignore[arg-type]
    )
