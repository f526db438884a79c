"""The simulated airframe: the paper's plant flown by the paper's inner adaptive attitude law.

This is what sits behind the autopilot's attitude setpoint, on a real vehicle the autopilot's
attitude and rate controllers plus the physics. Both the in-process study and the MAVLink vehicle
use it: `advance(command, duration)` holds the outer loop's command (U1, R_d, rate feed-forward)
and steps the inner law every inner period and the RK4 plant every plant period.
"""

from __future__ import annotations

from dataclasses import dataclass

from offboard.control.attitude import AttitudeAdaptiveState, AttitudeParams, attitude_law
from offboard.control.linalg import ZERO3
from offboard.control.types import AttitudeThrustCommand, RotationalState, TranslationalState
from sim.dynamics import PlantParams, PlantState, is_finite_state, pack, rk4_step, unpack


@dataclass(frozen=True, slots=True)
class AirframeRates:
    """inner_hz: attitude-law rate; plant_hz: integrator rate (an integer multiple of inner_hz)."""

    inner_hz: float = 1000.0
    plant_hz: float = 1000.0

    def __post_init__(self):
        if self.inner_hz <= 0 or self.plant_hz <= 0:
            raise ValueError("rates must be positive")
        ratio = self.plant_hz / self.inner_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"plant_hz {self.plant_hz} must be an integer multiple of inner_hz {self.inner_hz}")


# re-orthonormalise R every this many plant steps (RK4's drift off SO(3) is ~1e-13 per step)
RENORMALIZE_EVERY = 10


class Airframe:
    """Mutable simulation of the plant and inner loop. Time t_s is simulated time in s."""

    def __init__(
        self,
        plant: PlantParams,
        attitude: AttitudeParams,
        rates: AirframeRates,
        initial: PlantState = PlantState(),
        t0_s: float = 0.0,
    ):
        self.plant = plant
        self.attitude = attitude
        self.rates = rates
        self.x = pack(initial)
        self.t_s = t0_s
        self.attitude_adaptive = AttitudeAdaptiveState()
        self.last_torque_flu_n_m = ZERO3
        self.last_thrust_n = 0.0
        self._inner_dt = 1.0 / rates.inner_hz
        self._plant_dt = 1.0 / rates.plant_hz
        self._substeps = int(round(rates.plant_hz / rates.inner_hz))
        self._inner_count = 0  # steps taken, so that time does not drift by float accumulation
        self._plant_count = 0
        self._t0 = t0_s

    # -- views ------------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        return unpack(self.x)

    def translational(self) -> TranslationalState:
        x = self.x
        return TranslationalState((x[0], x[1], x[2]), (x[3], x[4], x[5]))

    def rotational(self) -> RotationalState:
        x = self.x
        return RotationalState(tuple(x[6:15]), (x[15], x[16], x[17]))  # type: ignore[arg-type]

    def is_finite(self) -> bool:
        return is_finite_state(self.x)

    # -- stepping ---------------------------------------------------------------------------
    def inner_steps_for(self, duration_s: float) -> int:
        return max(1, int(round(duration_s / self._inner_dt)))

    def advance(self, cmd: AttitudeThrustCommand, duration_s: float) -> None:
        """Hold `cmd` for duration_s (rounded to whole inner periods) of simulated time."""
        for _ in range(self.inner_steps_for(duration_s)):
            self.inner_step(cmd)

    def inner_step(self, cmd: AttitudeThrustCommand) -> None:
        x = self.x
        rot = RotationalState(x[6:15], (x[15], x[16], x[17]))
        out = attitude_law(rot, cmd, self.attitude, self.attitude_adaptive, self._inner_dt)
        self.attitude_adaptive = out.adaptive
        tau = out.torque_flu_n_m
        u = (cmd.thrust_n, tau[0], tau[1], tau[2])
        self.last_torque_flu_n_m = tau
        self.last_thrust_n = cmd.thrust_n
        t = self.t_s
        for _ in range(self._substeps):
            self._plant_count += 1
            x = rk4_step(t, x, u, self._plant_dt, self.plant, renormalize=self._plant_count % RENORMALIZE_EVERY == 0)
            t += self._plant_dt
        self.x = x
        self._inner_count += 1
        self.t_s = self._t0 + self._inner_count * self._inner_dt
