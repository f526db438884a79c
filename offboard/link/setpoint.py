"""SET_ATTITUDE_TARGET encoding: the controller's command (ENU/FLU, Newtons) as the autopilot's
attitude setpoint (NED/FRD quaternion [w, x, y, z], FRD body rates, normalized thrust).

Every frame conversion goes through `offboard.conversions.frames`. A setpoint is validated before it is
encoded: finite fields, a unit quaternion (ArduPilot holds on one whose norm is off by > 1e-3),
thrust in [0, 1], tilt within the configured limit. Anything else raises `InvalidSetpointError` and
is never sent.

type_mask (ATTITUDE_TARGET_TYPEMASK): bits 1/2/4 ignore the body roll/pitch/yaw rate; the link
sets only those (the attitude and the thrust are always sent). Rates are sent all or none
(ArduPilot rejects a partial set). With an attitude, PX4 uses only the yaw rate (mavlink_receiver
copies body_yaw_rate to yaw_sp_move_rate, the yaw feed-forward) and ignores the roll and pitch
rates; ArduPilot uses all three as the feed-forward of its input shaping (ModeGuided::set_angle ->
AC_AttitudeControl::input_quaternion). The simulated vehicle's personalities do the same, for the
paper's inner loop and for the identified one (sim/personality_px4.py, sim/inner_loop_model.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Mat3, Vec3, is_finite
from offboard.control.types import AttitudeThrustCommand
from offboard.conversions import frames
from offboard.conversions.thrust_model import ThrustModel

RATES_IGNORE = (
    mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)

# Our own output check: the quaternions we send are normalised in float64, so anything further
# from unit norm is a bug here (ArduPilot's acceptance limit, 1e-3, is the simulator's concern).
SENT_QUAT_NORM_TOLERANCE = 1e-6


class InvalidSetpointError(ValueError):
    """A setpoint that must not be sent (non-finite, non-unit quaternion, out of range)."""


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """What goes into SET_ATTITUDE_TARGET.

    q_wxyz_ned_frd: attitude of body FRD relative to LOCAL_NED, [w, x, y, z], unit, w >= 0.
    rate_frd_rad_s: body-rate feed-forward in FRD, rad/s, or None to ignore the rates.
    thrust_norm: collective thrust in [0, 1] (the autopilot's own normalization).
    """

    q_wxyz_ned_frd: tuple[float, float, float, float]
    rate_frd_rad_s: Vec3 | None
    thrust_norm: float

    @property
    def type_mask(self) -> int:
        return RATES_IGNORE if self.rate_frd_rad_s is None else 0


@dataclass(frozen=True, slots=True)
class ThrustRange:
    """Normalized thrust limits applied at the link (clamp), derived from the config's Newtons."""

    lo: float = 0.0
    hi: float = 1.0


def thrust_range(model: ThrustModel, thrust_min_n: float, thrust_max_n: float) -> ThrustRange:
    lo = model.norm_from_newtons(thrust_min_n)
    hi = model.norm_from_newtons(thrust_max_n)
    return ThrustRange(max(0.0, lo), min(1.0, hi))


def q_wxyz_ned_frd_of(R_enu_from_flu: Mat3) -> tuple[float, float, float, float]:
    """The MAVLink quaternion of an ENU/FLU attitude."""
    return frames.quat_wxyz_from_matrix(frames.R_ned_from_frd_of(R_enu_from_flu))


def setpoint_from_command(
    cmd: AttitudeThrustCommand,
    model: ThrustModel,
    limits: ThrustRange = ThrustRange(),
    with_rates: bool = True,
    max_tilt_rad: float | None = None,
) -> AttitudeSetpoint:
    """Convert the outer loop's command; raises InvalidSetpointError on anything non-finite, and
    on a tilt above max_tilt_rad (the outer loop's limit; checked again here, at the wire)."""
    R = cmd.R_enu_from_flu_d
    if not (math.isfinite(cmd.thrust_n) and is_finite(R)):
        raise InvalidSetpointError(f"non-finite command (thrust {cmd.thrust_n} N)")
    if max_tilt_rad is not None and R[8] < math.cos(max_tilt_rad) - 1e-9:  # R22 = cos(tilt), ENU or NED
        raise InvalidSetpointError(
            f"tilt {math.degrees(math.acos(max(-1.0, min(1.0, R[8])))):.2f} deg exceeds the limit "
            f"{math.degrees(max_tilt_rad):.2f} deg"
        )
    q = q_wxyz_ned_frd_of(R)
    rate = frames.frd_from_flu(cmd.rate_flu_rad_s_d) if with_rates else None
    thrust = model.norm_from_newtons(cmd.thrust_n, limits.lo, limits.hi)
    sp = AttitudeSetpoint(q, rate, thrust)
    validate(sp)
    return sp


def hold_setpoint(R_enu_from_flu: Mat3, thrust_norm: float) -> AttitudeSetpoint:
    """A 'safe' setpoint: the given attitude, no rates, the given thrust (pre-stream)."""
    sp = AttitudeSetpoint(q_wxyz_ned_frd_of(R_enu_from_flu), None, thrust_norm)
    validate(sp)
    return sp


def level_attitude_enu(yaw_enu_rad: float) -> Mat3:
    """Level attitude with the given ENU heading (for pre-stream on the ground)."""
    return frames.matrix_from_euler_zyx(0.0, 0.0, yaw_enu_rad)


def tilt_rad_of_q(q_wxyz_ned_frd) -> float:
    """Angle between body z and world vertical of a NED/FRD quaternion."""
    R = frames.matrix_from_quat_wxyz(q_wxyz_ned_frd)
    return math.acos(max(-1.0, min(1.0, R[8])))


def validate(sp: AttitudeSetpoint, max_tilt_rad: float | None = None) -> None:
    q = sp.q_wxyz_ned_frd
    values = list(q) + [sp.thrust_norm] + (list(sp.rate_frd_rad_s) if sp.rate_frd_rad_s is not None else [])
    if not is_finite(values):
        raise InvalidSetpointError(f"non-finite setpoint {sp}")
    if frames.quat_norm_error(q) > SENT_QUAT_NORM_TOLERANCE:
        raise InvalidSetpointError(f"quaternion {q} is not unit")
    if not 0.0 <= sp.thrust_norm <= 1.0:
        raise InvalidSetpointError(f"normalized thrust {sp.thrust_norm} outside [0, 1]")
    if max_tilt_rad is not None and tilt_rad_of_q(q) > max_tilt_rad + 1e-6:
        raise InvalidSetpointError(
            f"tilt {math.degrees(tilt_rad_of_q(q)):.2f} deg exceeds the limit {math.degrees(max_tilt_rad):.2f} deg"
        )


def encode(mav, sp: AttitudeSetpoint, target_system: int, target_component: int, time_boot_ms: int):
    """A pymavlink SET_ATTITUDE_TARGET message for `sp` (mav: a pymavlink MAVLink object)."""
    rate = sp.rate_frd_rad_s if sp.rate_frd_rad_s is not None else (0.0, 0.0, 0.0)
    return mav.set_attitude_target_encode(
        int(time_boot_ms) & 0xFFFFFFFF,
        target_system,
        target_component,
        sp.type_mask,
        [float(c) for c in sp.q_wxyz_ned_frd],
        float(rate[0]),
        float(rate[1]),
        float(rate[2]),
        float(sp.thrust_norm),
    )
