"""The true vehicle's physical parameters, as the config's `[plant]` table declares them.

The simulator (`sim.dynamics`) flies these; the controller never reads them (it has the nominal
`[model]`). They live here, beside the config that parses them, so that `offboard` does not import
`sim`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.linalg import ZERO3, Vec3


@dataclass(frozen=True, slots=True)
class SinusoidalDisturbance:
    """d(t) = bias + amplitude sin(omega t + phase), per axis, in the unit of its use (N or N m)."""

    bias: Vec3 = ZERO3
    amplitude: Vec3 = ZERO3
    omega_rad_s: float = 1.0
    phase_rad: float = 0.0

    def at(self, t_s: float) -> Vec3:
        s = math.sin(self.omega_rad_s * t_s + self.phase_rad)
        b, a = self.bias, self.amplitude
        return (b[0] + a[0] * s, b[1] + a[1] * s, b[2] + a[2] * s)

    def scaled(self, k: float) -> SinusoidalDisturbance:
        b, a = self.bias, self.amplitude
        return SinusoidalDisturbance(
            (k * b[0], k * b[1], k * b[2]), (k * a[0], k * a[1], k * a[2]), self.omega_rad_s, self.phase_rad
        )


@dataclass(frozen=True, slots=True)
class PlantParams:
    """The true vehicle: mass (kg), diag inertia (kg m^2, FLU), diag drag A (N per m/s, ENU),
    gravity (m/s^2), force disturbance (N, ENU), torque disturbance (N m, FLU)."""

    mass_kg: float = 1.6
    inertia_kg_m2: Vec3 = (0.0048, 0.008, 0.008)
    drag_kg_s: Vec3 = (0.0005, 0.0005, 0.0005)
    gravity_m_s2: float = 9.8
    force_disturbance_n: SinusoidalDisturbance = SinusoidalDisturbance()
    torque_disturbance_n_m: SinusoidalDisturbance = SinusoidalDisturbance()
