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
estimate is projected onto |d_hat_i| <= d_max and held while |e_R| exceeds a threshold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from offboard.control.linalg import ZERO3, Mat3, Vec3, mat_T_mul
from offboard.control.types import AttitudeThrustCommand, RobustForm, RotationalState


class AttitudeErrorForm(str, Enum):
    PAPER = "paper"  # 1 / (2 (1 + tr))
    SQRT = "sqrt"  # 1 / (2 sqrt(1 + tr))


@dataclass(frozen=True, slots=True)
class AttitudeParams:
    """Gains of the inner loop, body FLU.

    inertia_kg_m2: the controller's nominal diag(J). k3 (N m per unit e_R), k4 (N m s/rad).
    adapt_lambda, adapt_sigma (rad/s): the paper's bound-estimate law; lambda 0 turns it off.
    disturbance_gain: gamma_a (N m per rad of accumulated rate error), 0 = off; disturbance_cross:
    c_a (1/s), the weight of e_R in the update; disturbance_max_n_m: projection bound;
    disturbance_freeze_error: |e_R| above which the estimate is held (a large error is a manoeuvre
    the loop is still catching up with, not a disturbance: integrating it winds the estimate up
    against the projection bound).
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
    disturbance_freeze_error: float = math.inf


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
    """One step of the inner law: torque (N m, FLU) and the adaptive states advanced by dt_s.

    Written out per component: it runs at >= 1 kHz in the simulation (see `linalg` on speed)."""
    R, w = state.R_enu_from_flu, state.rate_flu_rad_s
    Re = mat_T_mul(cmd.R_enu_from_flu_d, R)  # R_d^T R; R^T R_d is its transpose
    s = 1.0 + Re[0] + Re[4] + Re[8]
    bad = not s > _TRACE_FLOOR
    if bad:
        s = _TRACE_FLOOR
    c = 1.0 / (2.0 * s) if params.error_form is AttitudeErrorForm.PAPER else 0.5 / math.sqrt(s)
    eRx, eRy, eRz = c * (Re[7] - Re[5]), c * (Re[2] - Re[6]), c * (Re[3] - Re[1])
    wx, wy, wz = w
    # desired rate and its derivative in the current body frame: R^T R_d w_d = Re^T w_d
    a, b_ = cmd.rate_flu_rad_s_d, cmd.rate_dot_flu_rad_s2_d
    if a[0] or a[1] or a[2] or b_[0] or b_[1] or b_[2]:
        wdx = Re[0] * a[0] + Re[3] * a[1] + Re[6] * a[2]
        wdy = Re[1] * a[0] + Re[4] * a[1] + Re[7] * a[2]
        wdz = Re[2] * a[0] + Re[5] * a[1] + Re[8] * a[2]
        wddx = Re[0] * b_[0] + Re[3] * b_[1] + Re[6] * b_[2]
        wddy = Re[1] * b_[0] + Re[4] * b_[1] + Re[7] * b_[2]
        wddz = Re[2] * b_[0] + Re[5] * b_[1] + Re[8] * b_[2]
    else:
        wdx = wdy = wdz = wddx = wddy = wddz = 0.0
    ewx, ewy, ewz = wx - wdx, wy - wdy, wz - wdz
    Jx, Jy, Jz = params.inertia_kg_m2
    # w x Jw (gyroscopic, cancelled) and w x (R^T R_d w_d) (feed-forward, erratum 3 sign)
    gx, gy, gz = (Jz - Jy) * wy * wz, (Jx - Jz) * wz * wx, (Jy - Jx) * wx * wy
    cx, cy, cz = wy * wdz - wz * wdy, wz * wdx - wx * wdz, wx * wdy - wy * wdx
    sigma = params.adapt_sigma
    if params.robust_form is RobustForm.NORM:
        dx = dy = dz = math.sqrt(ewx * ewx + ewy * ewy + ewz * ewz) + sigma
    else:
        dx, dy, dz = abs(ewx) + sigma, abs(ewy) + sigma, abs(ewz) + sigma
    (etx, ety, etz), (hx, hy, hz) = adaptive.eta_hat_n_m, adaptive.torque_hat_n_m
    k3, k4 = params.k3, params.k4
    torque = (
        -k3[0] * eRx - k4[0] * ewx - etx * ewx / dx - hx + gx + Jx * (wddx - cx),
        -k3[1] * eRy - k4[1] * ewy - ety * ewy / dy - hy + gy + Jy * (wddy - cy),
        -k3[2] * eRz - k4[2] * ewz - etz * ewz / dz - hz + gz + Jz * (wddz - cz),
    )
    lam = params.adapt_lambda * dt_s
    if lam:
        eta = (etx + lam * ewx * ewx / dx, ety + lam * ewy * ewy / dy, etz + lam * ewz * ewz / dz)
    else:
        eta = adaptive.eta_hat_n_m
    gam = params.disturbance_gain
    if (gam[0] or gam[1] or gam[2]) and eRx * eRx + eRy * eRy + eRz * eRz <= params.disturbance_freeze_error**2:
        k, lim = params.disturbance_cross, params.disturbance_max_n_m
        hat = (
            min(lim, max(-lim, hx + dt_s * gam[0] * (ewx + k * eRx))),
            min(lim, max(-lim, hy + dt_s * gam[1] * (ewy + k * eRy))),
            min(lim, max(-lim, hz + dt_s * gam[2] * (ewz + k * eRz))),
        )
    else:
        hat = adaptive.torque_hat_n_m
    return AttitudeLawOutput(torque, AttitudeAdaptiveState(eta, hat), (eRx, eRy, eRz), (ewx, ewy, ewz), bad)
