"""The outer loop as one step: position law -> thrust vector -> (U1, R_d) with limits, and the
adaptive laws advanced, for Methods 1, 2 and 3.

    outer_step(state, ref, params, adaptive, dt) -> (command, adaptive', diagnostics)

The thrust vector is F = m_nominal a_cmd (ENU, N); see `position` for the laws and
`thrust_attitude` for the limits. A state or reference outside the bounds' domain raises
`OutOfBoundsError`; a non-finite result raises `NonFiniteCommandError`. The caller (the runner or
the simulation) decides what to do about either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from offboard.control.barrier import PositionBounds
from offboard.control.linalg import ZERO3, Vec3, is_finite
from offboard.control.position import (
    BacksteppingParams,
    NominalModel,
    PDParams,
    PositionAdaptiveState,
    PositionLawOutput,
    backstepping_law,
    integrate_adaptive,
    pd_law,
)
from offboard.control.thrust_attitude import LimitedThrust, ThrustLimits, attitude_thrust_from_force
from offboard.control.types import AttitudeThrustCommand, ReferenceSample, TranslationalState


class Method(str, Enum):
    ADAPTIVE = "adaptive"  # Method 1
    NON_ADAPTIVE = "non_adaptive"  # Method 2
    PD = "pd"  # Method 3


class NonFiniteCommandError(ArithmeticError):
    """The law produced NaN or inf; nothing must be sent."""


@dataclass(frozen=True, slots=True)
class OuterParams:
    method: Method
    bounds: PositionBounds
    model: NominalModel
    backstepping: BacksteppingParams
    pd: PDParams
    limits: ThrustLimits


@dataclass(frozen=True, slots=True)
class OuterDiagnostics:
    accel_cmd_enu_m_s2: Vec3
    thrust_enu_n: Vec3
    tilt_limited: bool
    thrust_limited: bool
    eps1: Vec3 = ZERO3
    eps2: Vec3 = ZERO3


def position_law(
    state: TranslationalState, ref: ReferenceSample, params: OuterParams, adaptive: PositionAdaptiveState
) -> PositionLawOutput:
    """The method's law: the thrust acceleration it wants (ENU, m/s^2, gravity included)."""
    if params.method is Method.PD:
        return pd_law(state, ref, params.model, params.pd)
    if params.method is Method.NON_ADAPTIVE:
        adaptive = PositionAdaptiveState()
    return backstepping_law(state, ref, params.bounds, params.model, params.backstepping, adaptive)


def command_from_accel(
    accel_enu_m_s2: Vec3, ref: ReferenceSample, params: OuterParams, thrust_scale: float = 1.0
) -> tuple[AttitudeThrustCommand, LimitedThrust]:
    """The thrust vector m a / thrust_scale (the learnt thrust effectiveness, `position`) as
    (U1, R_d) with the tilt and thrust limits; raises NonFiniteCommandError for anything that must
    not be sent."""
    m = params.model.mass_kg / thrust_scale
    a = accel_enu_m_s2
    force = (m * a[0], m * a[1], m * a[2])
    cmd, limited = attitude_thrust_from_force(
        force, ref.yaw_enu_rad, ref.yaw_rate_rad_s, ref.yaw_acc_rad_s2, params.limits
    )
    if not (is_finite(force) and math.isfinite(cmd.thrust_n) and is_finite(cmd.R_enu_from_flu_d)):
        raise NonFiniteCommandError(f"outer loop produced a non-finite command from force {force}")
    return cmd, limited


def advance_adaptive(
    adaptive: PositionAdaptiveState, out: PositionLawOutput, params: OuterParams, limited: LimitedThrust, dt_s: float
) -> PositionAdaptiveState:
    """The adaptive laws over dt_s (Method 1 only); the disturbance estimate is held while a limit
    is active (see `position`)."""
    if params.method is not Method.ADAPTIVE:
        return adaptive if params.method is Method.PD else PositionAdaptiveState()
    bs = params.backstepping
    return integrate_adaptive(
        adaptive,
        out,
        dt_s,
        bs.disturbance_max_m_s2,
        freeze_disturbance=limited.tilt_limited or limited.thrust_limited,
        thrust_scale_range=(bs.thrust_scale_min, bs.thrust_scale_max),
    )


def outer_step(
    state: TranslationalState,
    ref: ReferenceSample,
    params: OuterParams,
    adaptive: PositionAdaptiveState,
    dt_s: float,
) -> tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics]:
    out = position_law(state, ref, params, adaptive)
    scale = adaptive.thrust_scale_hat if params.method is Method.ADAPTIVE else 1.0
    cmd, limited = command_from_accel(out.accel_cmd_enu_m_s2, ref, params, scale)
    adaptive = advance_adaptive(adaptive, out, params, limited, dt_s)
    a = out.accel_cmd_enu_m_s2
    diag = OuterDiagnostics(a, limited.thrust_enu_n, limited.tilt_limited, limited.thrust_limited, out.eps1, out.eps2)
    return cmd, adaptive, diag
