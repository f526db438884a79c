"""Value types shared by the control laws: states, references and commands, with frames and units.

All are frozen dataclasses of plain floats (see `linalg` for why not numpy arrays).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from offboard.control.linalg import IDENTITY3, ZERO3, Mat3, Vec3


class RobustForm(str, Enum):
    """How the robust term divides the bound estimate by the velocity error (erratum 5).

    NORM: the paper's `eta o eps / (||eps|| + sigma)`; the Lyapunov argument then covers only a
    disturbance bounded in norm. PER_AXIS: `eta_i eps_i / (|eps_i| + sigma)`, which closes the
    proof axis by axis. PER_AXIS is the default.
    """

    PER_AXIS = "per_axis"
    NORM = "norm"


@dataclass(frozen=True, slots=True)
class TranslationalState:
    """Position and velocity of the vehicle in world ENU (m, m/s)."""

    pos_enu_m: Vec3
    vel_enu_m_s: Vec3


@dataclass(frozen=True, slots=True)
class RotationalState:
    """Attitude (body FLU to world ENU) and body angular rate (FLU, rad/s)."""

    R_enu_from_flu: Mat3 = IDENTITY3
    rate_flu_rad_s: Vec3 = ZERO3


@dataclass(frozen=True, slots=True)
class ReferenceSample:
    """A point of the reference trajectory at one instant, world ENU.

    pos/vel/acc in m, m/s, m/s^2; yaw from east counter-clockwise in rad, with its rate (rad/s)
    and acceleration (rad/s^2).
    """

    pos_enu_m: Vec3
    vel_enu_m_s: Vec3 = ZERO3
    acc_enu_m_s2: Vec3 = ZERO3
    yaw_enu_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    yaw_acc_rad_s2: float = 0.0


@dataclass(frozen=True, slots=True)
class AttitudeThrustCommand:
    """What the outer loop hands to the inner loop (or sends as SET_ATTITUDE_TARGET).

    thrust_n: collective thrust along body +z (FLU), N, >= 0.
    R_enu_from_flu_d: desired attitude.
    rate_flu_rad_s_d / rate_dot_flu_rad_s2_d: desired body rate and its derivative (feed-forward),
    expressed in the desired body frame.
    """

    thrust_n: float
    R_enu_from_flu_d: Mat3 = IDENTITY3
    rate_flu_rad_s_d: Vec3 = ZERO3
    rate_dot_flu_rad_s2_d: Vec3 = ZERO3
