"""Ground contact and landed detection for the airframe (the plant itself has no ground).

The ground is the horizontal plane z = ground_z_enu_m (ENU, z up). After every inner step near
it, `Ground.constrain` stops the vehicle from going below it:

- below the plane: put back on it, vertical velocity no longer downward, horizontal velocity
  stopped (skids and legs have friction);
- on it with vertical thrust below the weight (it is pressed down): sitting still, level at its
  current heading, no rotation. A vehicle on its legs cannot tilt by commanding attitude with
  less than its weight of thrust; with more, it lifts off and the plant flies it.

`LandDetector` turns contact into the landed state an autopilot reports: landed after
`landed_after_s` of continuous contact with thrust below the weight, airborne as soon as it is
off the ground. Units: m, s, N.
"""

from __future__ import annotations

from dataclasses import dataclass

from offboard.conversions.frames import matrix_from_euler_zyx, yaw_of_matrix
from sim.dynamics import R22, R_ENU_FROM_FLU, RATE_FLU_RAD_S, VZ_ENU_M_S, Z_ENU_M, State

CONTACT_TOLERANCE_M = 1e-3


@dataclass(frozen=True, slots=True)
class GroundParams:
    ground_z_enu_m: float = 0.0
    landed_after_s: float = 0.5


class Ground:
    """Stateless-but-for-counters contact model acting on an Airframe's flat state `x`."""

    def __init__(self, params: GroundParams, mass_kg: float, gravity_m_s2: float):
        self.params = params
        self.weight_n = mass_kg * gravity_m_s2
        self.touchdowns = 0
        self._in_contact = False

    @property
    def z_m(self) -> float:
        return self.params.ground_z_enu_m

    def near(self, x: State, margin_m: float) -> bool:
        return x[Z_ENU_M] - self.params.ground_z_enu_m < margin_m

    def constrain(self, x: State, thrust_n: float) -> tuple[State, bool]:
        """(state on or above the ground, in_contact). x is the airframe's flat state (this runs
        inside the inner loop near the ground, so it works on the integrator's layout)."""
        gz = self.params.ground_z_enu_m
        z, vz = x[Z_ENU_M], x[VZ_ENU_M_S]
        if z > gz + CONTACT_TOLERANCE_M or (z >= gz and vz > 0.0):
            self._in_contact = False
            return x, False
        if not self._in_contact:
            self.touchdowns += 1
        self._in_contact = True
        vertical_thrust_n = thrust_n * x[R22]
        if vertical_thrust_n < self.weight_n:
            R = matrix_from_euler_zyx(0.0, 0.0, yaw_of_matrix(x[R_ENU_FROM_FLU]))
            return (x[0], x[1], gz, 0.0, 0.0, 0.0, *R, 0.0, 0.0, 0.0), True  # position, velocity, R, rates
        return (x[0], x[1], max(z, gz), 0.0, 0.0, max(vz, 0.0), *x[R_ENU_FROM_FLU], *x[RATE_FLU_RAD_S]), True


class LandDetector:
    """Landed once in contact with thrust below weight for landed_after_s; airborne when not."""

    def __init__(self, params: GroundParams, landed: bool):
        self.params = params
        self.landed = landed
        self._contact_s = params.landed_after_s if landed else 0.0

    def update(self, in_contact: bool, pressed_down: bool, dt_s: float) -> bool:
        if in_contact and pressed_down:
            self._contact_s += dt_s
            if self._contact_s >= self.params.landed_after_s - 1e-9:
                self.landed = True
        elif not in_contact:
            self._contact_s = 0.0
            self.landed = False
        return self.landed
