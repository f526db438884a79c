"""Collective thrust in Newtons <-> the normalized thrust [0, 1] that autopilots take.

The controller thinks in Newtons (U1). An autopilot's attitude setpoint carries a normalized thrust
whose meaning is the vehicle's: PX4 and ArduPilot both map it (after their own thrust curves) to
motor commands. The link between the two is the hover thrust: `hover_thrust_norm` hovers a vehicle
of the controller's nominal mass, so `thrust_norm = U1 / (m g) * hover_thrust_norm`, linear (PX4's
SIH and ArduPilot's MOT_THST_EXPO = 0 are close to linear over the flying range). Whatever this
misses, the controller's adaptive part absorbs as a force disturbance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ThrustModel:
    """hover_thrust_norm in (0, 1): normalized thrust that hovers mass_kg under gravity_m_s2."""

    mass_kg: float
    gravity_m_s2: float
    hover_thrust_norm: float

    def __post_init__(self) -> None:
        if not 0.0 < self.hover_thrust_norm < 1.0:
            raise ValueError(f"hover thrust {self.hover_thrust_norm} must be in (0, 1)")
        if not (self.mass_kg > 0 and self.gravity_m_s2 > 0):
            raise ValueError("mass and gravity must be positive")

    @property
    def newtons_per_unit(self) -> float:
        """N of thrust per 1.0 normalized (the thrust the model believes full throttle gives)."""
        return self.mass_kg * self.gravity_m_s2 / self.hover_thrust_norm

    def norm_from_newtons(self, thrust_n: float, lo: float = 0.0, hi: float = 1.0) -> float:
        """Normalized thrust for thrust_n, clamped to [lo, hi]; NaN maps to lo (never sent)."""
        if not math.isfinite(thrust_n):
            return lo
        return min(hi, max(lo, thrust_n / self.newtons_per_unit))
