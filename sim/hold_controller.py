"""The vehicle's own position controller: what flies HOLD, POSITION, TAKEOFF and LAND (PX4) and
LAND, the GUIDED hold and the climb-rate thrust of GUIDED_NOGPS (ArduPilot).

A real autopilot's position controller feeds its own attitude loop; this one feeds the paper's
inner law in the Airframe, exactly like an offboard attitude setpoint does. It is the project's PD
law (`offboard.control.position.pd_law`) with integral action, turned into (U1, R_d) by
`attitude_thrust_from_force` with the TRUE mass: a real autopilot learns its hover thrust
(PX4's hover-thrust estimator, ArduPilot's MOT_THST_HOVER learning), so its own modes hover
without the offset an offboard controller with nominal parameters sees.

    a_cmd = a_ref + g e3 + kp (p_ref - p) + kd (v_ref - v) + i,
    di/dt = ki (p_ref - p + tau_i (v_ref - v)),   |i| <= i_max    (world ENU, m/s^2)

integrated per axis only near the target (conditional anti-windup).

A velocity-only axis (LAND's descent, ArduPilot's climb rate) passes p_ref = p on that axis, so the
integral then acts on the velocity error alone. `reset()` clears the integral (mode entry).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.linalg import ZERO3, Vec3
from offboard.control.position import NominalModel, PDParams, pd_law
from offboard.control.thrust_attitude import ThrustLimits, attitude_thrust_from_force
from offboard.control.types import AttitudeThrustCommand, ReferenceSample, TranslationalState


@dataclass(frozen=True, slots=True)
class HoldGains:
    """kp (1/s^2), kd (1/s), ki (1/s^3 on position error), integral_tau_s: weight of the velocity
    error in the integral, i_max_m_s2: integral clamp; max_tilt_rad: tilt limit of own modes;
    integrate_within_m / _m_s: errors beyond which an axis's integral is held."""

    kp: Vec3 = (2.0, 2.0, 4.0)
    kd: Vec3 = (2.5, 2.5, 4.0)
    ki: Vec3 = (0.5, 0.5, 2.0)
    integral_tau_s: float = 0.5
    i_max_m_s2: float = 2.0
    max_tilt_rad: float = math.radians(35.0)
    integrate_within_m: float = 0.25
    integrate_within_m_s: float = 0.5


class HoldController:
    """Position/velocity hold with integral action, mass and gravity of the true vehicle."""

    def __init__(self, mass_kg: float, gravity_m_s2: float, gains: HoldGains, max_thrust_n: float):
        self.mass_kg = mass_kg
        self.gravity_m_s2 = gravity_m_s2
        self.gains = gains
        self.model = NominalModel(mass_kg, ZERO3, gravity_m_s2)
        self.pd = PDParams(gains.kp, gains.kd)
        self.limits = ThrustLimits(gains.max_tilt_rad, 0.05 * mass_kg * gravity_m_s2, max_thrust_n)
        self.integral_m_s2: Vec3 = ZERO3

    def reset(self) -> None:
        self.integral_m_s2 = ZERO3

    def _integrate(self, e_p: Vec3, e_v: Vec3, dt_s: float) -> None:
        """Conditional integration: an axis integrates only near its target (|e_p| below
        integrate_within_m, |e_v| below integrate_within_m_s), so a large move does not wind the
        integral up; it exists to cancel a steady bias, not to fly transients."""
        g = self.gains
        lim = g.i_max_m_s2
        i = self.integral_m_s2
        self.integral_m_s2 = tuple(  # type: ignore[assignment]
            min(lim, max(-lim, i[k] + dt_s * g.ki[k] * (e_p[k] + g.integral_tau_s * e_v[k])))
            if abs(e_p[k]) < g.integrate_within_m and abs(e_v[k]) < g.integrate_within_m_s
            else i[k]
            for k in range(3)
        )

    def update(self, state: TranslationalState, ref: ReferenceSample, dt_s: float) -> AttitudeThrustCommand:
        """(U1, R_d) that flies `state` to `ref` (world ENU); advances the integral by dt_s."""
        p, v = state.pos_enu_m, state.vel_enu_m_s
        e_p = (ref.pos_enu_m[0] - p[0], ref.pos_enu_m[1] - p[1], ref.pos_enu_m[2] - p[2])
        e_v = (ref.vel_enu_m_s[0] - v[0], ref.vel_enu_m_s[1] - v[1], ref.vel_enu_m_s[2] - v[2])
        a = pd_law(state, ref, self.model, self.pd).accel_cmd_enu_m_s2
        i = self.integral_m_s2
        m = self.mass_kg
        force = (m * (a[0] + i[0]), m * (a[1] + i[1]), m * (a[2] + i[2]))
        cmd, limited = attitude_thrust_from_force(force, ref.yaw_enu_rad, 0.0, 0.0, self.limits)
        if not (limited.tilt_limited or limited.thrust_limited):
            self._integrate(e_p, e_v, dt_s)
        return cmd

    def vertical_thrust_n(self, vel_up_m_s: float, vel_up_ref_m_s: float, cos_tilt: float, dt_s: float) -> float:
        """Collective thrust (N) that holds the climb rate vel_up_ref_m_s whatever the attitude
        (ArduPilot's GUIDED_NOGPS thrust-as-climb-rate, and its level-and-hold after GUID_TIMEOUT):
        vertical acceleration demand divided by the tilt (cos_tilt = R22, floored at 0.5)."""
        g = self.gains
        e_v = vel_up_ref_m_s - vel_up_m_s
        a_z = self.gravity_m_s2 + g.kd[2] * e_v + self.integral_m_s2[2]
        thrust_n = self.mass_kg * a_z / max(cos_tilt, 0.5)
        thrust_n = min(self.limits.thrust_max_n, max(self.limits.thrust_min_n, thrust_n))
        i = self.integral_m_s2
        lim = g.i_max_m_s2
        if abs(e_v) < g.integrate_within_m_s:
            self.integral_m_s2 = (i[0], i[1], min(lim, max(-lim, i[2] + dt_s * g.ki[2] * g.integral_tau_s * e_v)))
        return thrust_n
