"""The autopilot core's flying: from the behaviour (and the client's setpoint) to the command the
inner loop holds, and the airframe stepped through one control period with ground contact.

`FlightControl` owns what the behaviours fly by: the own-mode target (`hold_pos_enu_m`,
`hold_yaw_enu_rad`), the take-off target and speed, the landing speed, the position controller
(`HoldController`), and the attitude reference of a rates-only setpoint, which turns at the
commanded rate inner step by inner step. It also keeps what ATTITUDE_TARGET reports.
"""

from __future__ import annotations

from offboard.control.attitude import AttitudeAdaptiveState
from offboard.control.linalg import ZERO3, Mat3, Vec3, mat_mul, orthonormalize, rodrigues
from offboard.control.types import AttitudeThrustCommand, ReferenceSample
from offboard.conversions.frames import (
    R_ned_from_frd_of,
    frd_from_flu,
    matrix_from_euler_zyx,
    quat_wxyz_from_matrix,
    yaw_of_matrix,
)
from sim.airframe import Airframe
from sim.dynamics import PlantState
from sim.ground import Ground
from sim.hold_controller import HoldController
from sim.personality import Behaviour
from sim.setpoint import ExternalSetpoint, PositionTarget
from sim.streams import AttitudeTargetReport

GROUND_CHECK_MARGIN_M = 0.5  # step the plant inner period by inner period below this height
OWN_MODES = (Behaviour.HOLD, Behaviour.LAND, Behaviour.TAKEOFF, Behaviour.LEVEL_ALT_HOLD)


class FlightControl:
    """What the core flies, and the airframe stepped with ground contact (see module docstring)."""

    def __init__(self, airframe: Airframe, ground: Ground, hold: HoldController, yaw_enu_rad: float):
        self.airframe = airframe
        self.ground = ground
        self.hold = hold
        self.behaviour = Behaviour.IDLE
        self.hold_pos_enu_m: Vec3 = airframe.pos_enu_m
        self.hold_yaw_enu_rad = yaw_enu_rad
        self.takeoff_z_enu_m = 0.0
        self.takeoff_speed_m_s = 1.0
        self.takeoff_spool_s = 0.0  # ground idle left before the take-off climbs
        self.land_speed_m_s = 0.7
        self._rate_R_d: Mat3 | None = None  # the turning attitude reference of a rates-only setpoint
        self._last_cmd = AttitudeThrustCommand(0.0, airframe.R_enu_from_flu)
        self._last_thrust_norm = 0.0
        self._target = AttitudeTargetReport()
        self._target_stale = True

    def enter(self, behaviour: Behaviour, hold_at_enu_m: Vec3 | None = None) -> None:
        """Switch what the core flies. The own-mode target is `hold_at_enu_m`, or where the vehicle
        stops (current position plus a braking distance). The position controller's integral is
        kept between its own modes (Hold, Takeoff, Land: one controller, as PX4's) and starts
        fresh when it takes over from the client or from idle."""
        if behaviour in OWN_MODES:
            if self.behaviour not in OWN_MODES:
                self.hold.reset()
            if hold_at_enu_m is not None:
                self.hold_pos_enu_m = tuple(hold_at_enu_m)  # type: ignore[assignment]
            else:
                p, v = self.airframe.pos_enu_m, self.airframe.vel_enu_m_s
                self.hold_pos_enu_m = (p[0] + 0.3 * v[0], p[1] + 0.3 * v[1], p[2] + 0.3 * v[2])
            self.hold_yaw_enu_rad = yaw_of_matrix(self.airframe.R_enu_from_flu)
        self.behaviour = behaviour

    def start_takeoff(self, z_enu_m: float, speed_m_s: float, spool_up_s: float = 0.0) -> None:
        """The take-off's target and climb speed, climbing after spool_up_s at ground idle."""
        self.takeoff_z_enu_m, self.takeoff_speed_m_s, self.takeoff_spool_s = z_enu_m, speed_m_s, spool_up_s

    # ---- the command --------------------------------------------------------------------------
    def command(self, armed: bool, landed: bool, sp: ExternalSetpoint | None, dt: float) -> AttitudeThrustCommand:
        """The command of this control period (advances the position controller by dt)."""
        idle = AttitudeThrustCommand(0.0, self.airframe.R_enu_from_flu)
        if not armed:
            return idle
        b = self.behaviour
        if b is Behaviour.EXTERNAL:
            return idle if sp is None else self._external(sp, landed, dt)
        if b is Behaviour.IDLE or (landed and b is not Behaviour.TAKEOFF):
            return idle
        return self._own_mode(b, dt)

    def _external(self, sp: ExternalSetpoint, landed: bool, dt: float) -> AttitudeThrustCommand:
        if sp.position is None:
            return self._attitude_setpoint(sp, landed, dt)
        if landed and not (sp.lifts_off and self._position_target_lifts(sp.position)):
            return AttitudeThrustCommand(0.0, self.airframe.R_enu_from_flu)  # on the ground at idle
        return self.hold.update(self.airframe.translational(), self._position_reference(sp.position, dt), dt)

    def _own_mode(self, b: Behaviour, dt: float) -> AttitudeThrustCommand:
        """LEVEL_ALT_HOLD, HOLD, TAKEOFF, LAND: the position controller flies."""
        af = self.airframe
        if b is Behaviour.LEVEL_ALT_HOLD:
            R_d = matrix_from_euler_zyx(0.0, 0.0, self.hold_yaw_enu_rad)
            return AttitudeThrustCommand(self.hold.vertical_thrust_n(af.vel_enu_m_s[2], 0.0, af.cos_tilt, dt), R_d)
        if b is Behaviour.HOLD:
            ref = self._hold_reference(ZERO3)
        elif b is Behaviour.TAKEOFF and self.takeoff_spool_s > 0.0:
            self.takeoff_spool_s -= dt  # spooling up: still on the ground at idle
            return AttitudeThrustCommand(0.0, af.R_enu_from_flu)
        elif b is Behaviour.TAKEOFF:
            ref = self._takeoff_reference(dt)
        else:  # LAND
            hp = self.hold_pos_enu_m
            ref = ReferenceSample(
                (hp[0], hp[1], af.pos_enu_m[2]), (0.0, 0.0, -self.land_speed_m_s), ZERO3, self.hold_yaw_enu_rad
            )
        return self.hold.update(af.translational(), ref, dt)

    def _hold_reference(self, vel_enu_m_s: Vec3) -> ReferenceSample:
        return ReferenceSample(self.hold_pos_enu_m, vel_enu_m_s, ZERO3, self.hold_yaw_enu_rad)

    def _takeoff_reference(self, dt: float) -> ReferenceSample:
        """The take-off climb: the target height moves up at the take-off speed."""
        zr = self.hold_pos_enu_m[2]
        z_next = min(self.takeoff_z_enu_m, max(zr, self.airframe.pos_enu_m[2] - 0.5) + self.takeoff_speed_m_s * dt)
        climbing = z_next < self.takeoff_z_enu_m
        self.hold_pos_enu_m = (self.hold_pos_enu_m[0], self.hold_pos_enu_m[1], z_next)
        return self._hold_reference((0.0, 0.0, self.takeoff_speed_m_s if climbing else 0.0))

    def _attitude_setpoint(self, sp: ExternalSetpoint, landed: bool, dt: float) -> AttitudeThrustCommand:
        R_now = self.airframe.R_enu_from_flu
        if sp.R_enu_from_flu_d is not None:
            R_d = sp.R_enu_from_flu_d
            self._rate_R_d = None
        else:
            # body rates only: the attitude reference turns at the commanded rate, inner step by
            # inner step (see advance), starting from the attitude of the moment
            if self._rate_R_d is None or landed:
                self._rate_R_d = R_now
            R_d = self._rate_R_d
        rate_ff = sp.feedforward_flu_rad_s  # what this autopilot uses of the sent rates
        if sp.thrust_n is not None:
            return AttitudeThrustCommand(sp.thrust_n, R_d, rate_ff)
        if landed and sp.climb_rate_m_s <= 0.0:
            return AttitudeThrustCommand(0.0, R_now)
        af = self.airframe
        thrust = self.hold.vertical_thrust_n(af.vel_enu_m_s[2], sp.climb_rate_m_s, af.cos_tilt, dt)
        return AttitudeThrustCommand(thrust, R_d, rate_ff)

    def _position_reference(self, t: PositionTarget, dt: float) -> ReferenceSample:
        """The hold controller's reference for a position target: per axis the target position,
        or (velocity control) the current position, and velocity likewise."""
        p, v = self.airframe.pos_enu_m, self.airframe.vel_enu_m_s
        pos = tuple(t.pos_enu_m[i] if t.pos_enu_m[i] is not None else p[i] for i in range(3))
        vel = tuple(
            t.vel_enu_m_s[i] if t.vel_enu_m_s[i] is not None else (0.0 if t.pos_enu_m[i] is not None else v[i])
            for i in range(3)
        )
        acc = tuple(a if a is not None else 0.0 for a in t.acc_enu_m_s2)
        if t.yaw_enu_rad is not None:
            self.hold_yaw_enu_rad = t.yaw_enu_rad
        elif t.yaw_rate_rad_s is not None:
            self.hold_yaw_enu_rad += t.yaw_rate_rad_s * dt
        return ReferenceSample(pos, vel, acc, self.hold_yaw_enu_rad)  # type: ignore[arg-type]

    def _position_target_lifts(self, t: PositionTarget) -> bool:
        """On the ground, a position target flies only when it asks to go up."""
        z, vz = t.pos_enu_m[2], t.vel_enu_m_s[2]
        return (z is not None and z > self.airframe.pos_enu_m[2] + 0.05) or (z is None and vz is not None and vz > 0.0)

    # ---- the airframe -------------------------------------------------------------------------
    def advance(self, cmd: AttitudeThrustCommand, dt: float, rates_only: bool) -> bool:
        """Advance the airframe one control period with ground contact; True when touching.
        rates_only: the attitude reference turns with the commanded rates."""
        af, ground = self.airframe, self.ground
        n = af.inner_steps_for(dt)
        contact = False
        if rates_only:
            R_d = cmd.R_enu_from_flu_d
            turn = rodrigues(cmd.rate_flu_rad_s_d, 1.0 / af.rates.inner_hz)
            for _ in range(n):
                af.inner_step(AttitudeThrustCommand(cmd.thrust_n, R_d, cmd.rate_flu_rad_s_d))
                R_d = orthonormalize(mat_mul(R_d, turn))
                if ground.near(af.x, GROUND_CHECK_MARGIN_M):
                    af.x, c = ground.constrain(af.x, cmd.thrust_n)
                    contact = contact or c
            self._rate_R_d = R_d
        elif not ground.near(af.x, GROUND_CHECK_MARGIN_M + abs(af.vel_enu_m_s[2]) * dt * 2):
            af.advance(cmd, dt)
        else:
            for _ in range(n):
                af.inner_step(cmd)
                af.x, c = ground.constrain(af.x, cmd.thrust_n)
                contact = contact or c
        return contact

    def put_down(self, before: PlantState) -> None:
        """After a non-finite state: on the ground below the last finite position, level at its
        heading, at rest, the attitude law's estimates cleared."""
        p = before.pos_enu_m
        R = matrix_from_euler_zyx(0.0, 0.0, yaw_of_matrix(before.R_enu_from_flu))
        self.airframe.state = PlantState((p[0], p[1], self.ground.z_m), ZERO3, R, ZERO3)
        self.airframe.attitude_adaptive = AttitudeAdaptiveState()

    # ---- what ATTITUDE_TARGET reports ------------------------------------------------------------
    def report(self, cmd: AttitudeThrustCommand, thrust_norm: float) -> None:
        self._last_cmd = cmd
        self._last_thrust_norm = thrust_norm
        self._target_stale = True

    def attitude_target(self, sp: ExternalSetpoint | None) -> AttitudeTargetReport:
        """Converted only when asked (ATTITUDE_TARGET is not sent every step)."""
        t = self._target
        if self._target_stale:
            cmd = self._last_cmd
            t.q_wxyz = quat_wxyz_from_matrix(R_ned_from_frd_of(cmd.R_enu_from_flu_d))
            external = sp if self.behaviour is Behaviour.EXTERNAL else None
            # a client's attitude setpoint is echoed with the rates it sent, also those PX4 ignores
            sent = external is not None and external.position is None
            rate_flu = external.rate_flu_rad_s_d if external is not None and sent else cmd.rate_flu_rad_s_d
            t.rate_frd_rad_s = frd_from_flu(rate_flu)
            t.thrust_norm = self._last_thrust_norm
            t.type_mask = external.type_mask if external is not None else 0
            self._target_stale = False
        return t
