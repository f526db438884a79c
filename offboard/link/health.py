"""The vehicle's own view of whether it can arm, and of its estimator's resets.

Fed with the vehicle's messages (the link subscribes it to MESSAGE_TYPES), pure otherwise:

- PX4: SYS_STATUS's pre-arm bit (MAV_SYS_STATUS_PREARM_CHECK in onboard_control_sensors_health;
  the recorded PX4 SIH boot sets it only once its checks pass, and never in `present`) and
  ESTIMATOR_STATUS's flags; its reason for a refusal is a "Preflight Fail: ..." STATUSTEXT, sent
  when an ARM is refused.
- ArduPilot: EKF_STATUS_REPORT's flags, SYS_STATUS's pre-arm bit when it is in `present`, and
  its "PreArm: ..." STATUSTEXTs (sent periodically while a check fails).

Estimator resets: PX4 counts them in ODOMETRY.reset_counter; ArduPilot does not publish one, so a
jump in LOCAL_POSITION_NED counts. Each reset carries its delta, what the estimate moved by at the
reset (ENU m, and the yaw in rad): the sample that shows it minus the one before moved on by that
one's velocity (and yaw rate), the way PX4's own flight tasks learn it from vehicle_local_position's
delta_xy / delta_z / delta_heading (MAVLink's ODOMETRY carries only the counter). Measured on PX4
SIH's in-flight reset 3 s after take-off (tests/data/px4-sih/runner-reset-failsafe): position
0.1 mm, yaw -5.5 deg. For ArduPilot the jump is: the new position further than POSITION_JUMP_M from the previous
one moved on by its velocity, for samples at most MAX_JUMP_GAP_S apart. Why 0.5 m: a real motion
that far from the constant-velocity prediction within 0.2 s needs 25 m/s^2 of unmodelled
acceleration (2.5 g, beyond what a multicopter under a position-constrained controller does); in
the recorded flights the largest sample-to-sample prediction error is 2.4 mm (ArduPilot SITL, 60 Hz
and 30 Hz) and 23 mm (PX4 SIH's noisy estimate, 30 Hz), while an EKF reset (a GPS glitch recovered,
a lane or origin change) moves the estimate by metres.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.control.linalg import Vec3, is_finite
from offboard.conversions import frames
from offboard.link.telemetry import odometry_to_enu

MESSAGE_TYPES = ("SYS_STATUS", "ESTIMATOR_STATUS", "EKF_STATUS_REPORT", "STATUSTEXT", "ODOMETRY", "LOCAL_POSITION_NED")
POSITION_JUMP_M = 0.5
MAX_JUMP_GAP_S = 0.2
PREARM_PREFIXES = ("PreArm:", "Preflight Fail", "Arming denied", "Arm:")

# what a local-position flight needs of the estimate (horizontal absolute position is not
# required: a vehicle indoors flies on a relative one); names from pymavlink's enums
NEEDED_PX4_FLAGS = (
    mav.ESTIMATOR_ATTITUDE,
    mav.ESTIMATOR_VELOCITY_HORIZ,
    mav.ESTIMATOR_VELOCITY_VERT,
    mav.ESTIMATOR_POS_HORIZ_REL,
    mav.ESTIMATOR_POS_VERT_ABS,
)
NEEDED_EKF_FLAGS = (
    mav.EKF_ATTITUDE,
    mav.EKF_VELOCITY_HORIZ,
    mav.EKF_VELOCITY_VERT,
    mav.EKF_POS_HORIZ_REL,
    mav.EKF_POS_VERT_ABS,
)
BAD_EKF_FLAGS = (mav.EKF_CONST_POS_MODE, mav.EKF_UNINITIALIZED, mav.EKF_GPS_GLITCHING)


def flag_names(enum: str, bits) -> str:
    """The pymavlink names of these bits of `enum` (e.g. "EKF_VELOCITY_HORIZ, EKF_POS_HORIZ_REL")."""
    return ", ".join(mav.enums[enum][b].name for b in bits)


@dataclass(frozen=True)
class Readiness:
    ready: bool
    reason: str  # what the vehicle is waiting for ("" when ready)


@dataclass
class Reset:
    """An estimator reset seen: when (monotonic receive time), how it showed, and what the estimate
    moved by (ENU m, yaw rad; None when the samples around it are too far apart to tell)."""

    rx_s: float
    detail: str
    delta_enu_m: Vec3 | None = None
    delta_yaw_rad: float | None = None


@dataclass(frozen=True)
class OdometrySample:
    """What a reset's delta is measured from: vehicle time (s), ENU position (m), velocity (m/s),
    yaw (rad) and yaw rate (rad/s, ENU: counter-clockwise from above)."""

    t_s: float
    pos_enu_m: Vec3
    vel_enu_m_s: Vec3
    yaw_enu_rad: float
    yaw_rate_enu_rad_s: float


@dataclass
class Health:
    """What the vehicle reports about its readiness and its estimator (see the module docstring).
    `jumps_count`: count LOCAL_POSITION_NED jumps as resets (ArduPilot, or PX4 without ODOMETRY);
    otherwise ODOMETRY.reset_counter changes count."""

    jumps_count: bool = False
    health_bits: int | None = None
    present_bits: int | None = None
    estimator_flags: int | None = None  # ESTIMATOR_STATUS
    ekf_flags: int | None = None  # EKF_STATUS_REPORT
    prearm_texts: deque = field(default_factory=lambda: deque(maxlen=10))  # (rx_s, text)
    reset_counter: int | None = None
    resets: list[Reset] = field(default_factory=list)
    _last_position: tuple[float, Vec3, Vec3] | None = None
    _last_odometry: OdometrySample | None = None

    def handle(self, msg, rx_s: float) -> None:
        kind = msg.get_type()
        if kind == "SYS_STATUS":
            self.health_bits = msg.onboard_control_sensors_health
            self.present_bits = msg.onboard_control_sensors_present
        elif kind == "ESTIMATOR_STATUS":
            self.estimator_flags = msg.flags
        elif kind == "EKF_STATUS_REPORT":
            self.ekf_flags = msg.flags
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            text = text.rstrip("\x00")
            if text.startswith(PREARM_PREFIXES):
                self.prearm_texts.append((rx_s, text))
        elif kind == "ODOMETRY":
            self._odometry_reset(msg, rx_s)
        elif kind == "LOCAL_POSITION_NED" and self.jumps_count:
            self._position_jump(msg, rx_s)

    def _odometry_reset(self, msg, rx_s: float) -> None:
        if self.jumps_count:
            return
        sample, counter = odometry_sample(msg), msg.reset_counter
        if self.reset_counter is not None and counter != self.reset_counter:
            delta = reset_delta(self._last_odometry, sample)
            detail = f"ODOMETRY.reset_counter {self.reset_counter} -> {counter}"
            self.resets.append(Reset(rx_s, detail, *(delta if delta is not None else (None, None))))
        self.reset_counter = counter
        if sample is not None:
            self._last_odometry = sample

    def _position_jump(self, msg, rx_s: float) -> None:
        pos, vel = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
        if not (is_finite(pos) and is_finite(vel)):
            return
        t = msg.time_boot_ms * 1e-3
        last, self._last_position = self._last_position, (t, pos, vel)
        if last is None:
            return
        jump = position_jump_m(last, (t, pos, vel))
        if jump is not None and jump > POSITION_JUMP_M:
            dt = t - last[0]
            e = frames.enu_from_ned(tuple(pos[i] - last[1][i] - last[2][i] * dt for i in range(3)))
            self.resets.append(
                Reset(rx_s, f"LOCAL_POSITION_NED jumped {jump:.2f} m (ENU {e[0]:+.2f}, {e[1]:+.2f}, {e[2]:+.2f})", e)
            )

    def last_prearm_text(self) -> str | None:
        return self.prearm_texts[-1][1] if self.prearm_texts else None

    def readiness(self, ardupilot: bool) -> Readiness:
        """Whether the vehicle reports it can arm, and if not, why (its own words first)."""
        missing = self._ardupilot_missing() if ardupilot else self._px4_missing()
        if not missing:
            return Readiness(True, "")
        text = self.last_prearm_text()
        reason = "; ".join(missing)
        return Readiness(False, f'"{text}"; {reason}' if text else reason)

    def _prearm_bit(self, required: bool) -> list[str]:
        if self.health_bits is None:
            return ["no SYS_STATUS yet"] if required else []
        reported = required or bool((self.present_bits or 0) & mav.MAV_SYS_STATUS_PREARM_CHECK)
        if reported and not self.health_bits & mav.MAV_SYS_STATUS_PREARM_CHECK:
            return ["pre-arm checks failing (SYS_STATUS)"]
        return []

    def _px4_missing(self) -> list[str]:
        out = self._prearm_bit(required=True)
        if self.estimator_flags is not None:
            flags = self.estimator_flags
            lacks = [b for b in NEEDED_PX4_FLAGS if not flags & b]
            if lacks:
                out.append(f"ESTIMATOR_STATUS flags {flags:#x} lack {flag_names('ESTIMATOR_STATUS_FLAGS', lacks)}")
        return out

    def _ardupilot_missing(self) -> list[str]:
        out = self._prearm_bit(required=False)
        flags = self.ekf_flags
        if flags is None:
            return [*out, "no EKF_STATUS_REPORT yet"]
        lacks = [b for b in NEEDED_EKF_FLAGS if not flags & b]
        bad = [b for b in BAD_EKF_FLAGS if flags & b]
        if lacks or bad:
            words = ([f"lack {flag_names('EKF_STATUS_FLAGS', lacks)}"] if lacks else []) + (
                [f"show {flag_names('EKF_STATUS_FLAGS', bad)}"] if bad else []
            )
            out.append(f"EKF_STATUS_REPORT flags {flags:#x} {' and '.join(words)}")
        return out


def position_jump_m(a: tuple[float, Vec3, Vec3], b: tuple[float, Vec3, Vec3]) -> float | None:
    """How far sample b (t s, position m, velocity m/s) is from sample a moved on by a's velocity;
    None when they are too far apart in time (or out of order) to tell."""
    dt = b[0] - a[0]
    if not 0.0 <= dt <= MAX_JUMP_GAP_S:
        return None
    return math.dist(b[1], tuple(a[1][i] + a[2][i] * dt for i in range(3)))


def odometry_sample(msg) -> OdometrySample | None:
    """The sample a reset's delta is measured from (None for a message that cannot be read)."""
    try:
        pos, vel, R, rate_flu = odometry_to_enu(
            msg.frame_id,
            msg.child_frame_id,
            (msg.x, msg.y, msg.z),
            msg.q,
            (msg.vx, msg.vy, msg.vz),
            (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
        )
    except (ValueError, ArithmeticError):
        return None
    # the body z rate as the heading rate: exact level, within 1 - cos(tilt) otherwise
    return OdometrySample(msg.time_usec * 1e-6, pos, vel, frames.yaw_of_matrix(R), rate_flu[2])


def reset_delta(before: OdometrySample | None, after: OdometrySample | None) -> tuple[Vec3, float] | None:
    """What the estimate moved by between two samples beyond its own motion (ENU m, yaw rad): after
    minus before moved on by its velocity and yaw rate; None when either is missing or they are
    more than MAX_JUMP_GAP_S apart (or out of order)."""
    if before is None or after is None:
        return None
    dt = after.t_s - before.t_s
    if not 0.0 <= dt <= MAX_JUMP_GAP_S:
        return None
    p, q, v = before.pos_enu_m, after.pos_enu_m, before.vel_enu_m_s
    delta = (q[0] - p[0] - v[0] * dt, q[1] - p[1] - v[1] * dt, q[2] - p[2] - v[2] * dt)
    return delta, frames.wrap_pi(after.yaw_enu_rad - before.yaw_enu_rad - before.yaw_rate_enu_rad_s * dt)
