"""The estimator's error, for a simulated vehicle that imitates a real one's estimate (pure, seeded).

A real autopilot reports an estimate, not the truth. Two effects dominate the recorded SITL flights
(see the README, "A simulated vehicle that predicts real flights"):

- PX4 SIH: its GNSS adds white noise (0.2 m horizontally, 0.5 m vertically) and the EKF, which
  takes its height from GNSS, passes it on low-pass filtered: the estimate wanders from the truth
  by a few decimetres over seconds. Modelled per axis as white noise through a first-order filter,
  i.e. a Gauss-Markov process e' = -e / tau + w, sampled exactly at each step:
  e_k+1 = a e_k + sqrt(1 - a^2) sigma n_k, a = exp(-dt / tau), n_k ~ N(0, 1), so that sigma is the
  error's RMS (the white noise w has the spectral density 2 sigma^2 / tau). The velocity estimate
  is left true (an EKF's velocity comes from the IMU, not differentiated GNSS).
- ArduPilot SITL: clean sensors; its estimate trails the truth (~20 mm at 0.6 m/s), modelled as a
  pure lag of position and velocity.

The attitude and rates are reported true. Off by default (all zero): the estimate is the truth.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, replace

from offboard.control.linalg import ZERO3, Vec3
from sim.dynamics import PlantState


@dataclass(frozen=True)
class EstimateErrorParams:
    """RMS of the error (m) per horizontal axis and vertically, the filter's time constant (s),
    the estimate's lag (s) and the seed; see the module docstring."""

    horizontal_m: float = 0.0
    vertical_m: float = 0.0
    time_constant_s: float = 1.0
    lag_s: float = 0.0
    seed: int = 0

    @property
    def enabled(self) -> bool:
        return self.horizontal_m > 0.0 or self.vertical_m > 0.0 or self.lag_s > 0.0

    @staticmethod
    def from_vehicle_table(t: dict) -> EstimateErrorParams:
        return EstimateErrorParams(
            t["estimate_error_horizontal_m"],
            t["estimate_error_vertical_m"],
            t["estimate_error_time_constant_s"],
            t["estimate_lag_s"],
            t["estimate_seed"],
        )


class EstimateError:
    """The error's state, advanced once per control period of dt_s by `step` (see module docstring)."""

    def __init__(self, params: EstimateErrorParams, dt_s: float):
        self.p = params
        self._rng = random.Random(params.seed)
        self._a = math.exp(-dt_s / params.time_constant_s)
        self._b = math.sqrt(1.0 - self._a * self._a)
        h, v = params.horizontal_m, params.vertical_m
        # start in the stationary distribution: the error is there from the start, as on PX4 SIH
        self.offset_enu_m: Vec3 = (self._rng.gauss(0.0, h), self._rng.gauss(0.0, h), self._rng.gauss(0.0, v))
        n = int(round(params.lag_s / dt_s))
        self._past: deque[tuple[Vec3, Vec3]] = deque(maxlen=n + 1)

    def step(self, pos_enu_m: Vec3, vel_enu_m_s: Vec3) -> None:
        """Advance one period; the truth of this instant enters the lag line."""
        a, b, g, (h, v) = self._a, self._b, self._rng.gauss, (self.p.horizontal_m, self.p.vertical_m)
        e = self.offset_enu_m
        self.offset_enu_m = (a * e[0] + b * g(0.0, h), a * e[1] + b * g(0.0, h), a * e[2] + b * g(0.0, v))
        self._past.append((pos_enu_m, vel_enu_m_s))

    def apply(self, truth: PlantState) -> PlantState:
        """The estimate of this instant: the truth lag_s ago (its oldest in the line), plus the error."""
        pos, vel = self._past[0] if self._past else (truth.pos_enu_m, truth.vel_enu_m_s)
        e = self.offset_enu_m if self.p.horizontal_m > 0.0 or self.p.vertical_m > 0.0 else ZERO3
        return replace(truth, pos_enu_m=(pos[0] + e[0], pos[1] + e[1], pos[2] + e[2]), vel_enu_m_s=vel)
