"""The estimator's error, for a simulated vehicle that imitates a real one's estimate (pure, seeded).

A real autopilot reports an estimate, not the truth. Two effects dominate the recorded SITL flights
(see docs/howto/vehicle-prediction.md, "A simulated vehicle that predicts real flights"):

- PX4 SIH: its GNSS adds white noise (0.2 m horizontally, 0.5 m vertically) and the EKF, which
  takes its height from GNSS, passes it on low-pass filtered: the estimate wanders from the truth
  by a few decimetres over seconds. Modelled per axis as white noise through a filter, sampled
  exactly at each step so that sigma is the error's RMS whatever dt:
  - "first-order" (the default): a Gauss-Markov process e' = -e / tau + w,
    e_k+1 = a e_k + sqrt(1 - a^2) sigma n_k, a = exp(-dt / tau), n_k ~ N(0, 1) (w has the
    spectral density 2 sigma^2 / tau); autocorrelation exp(-|t| / tau).
  - "second-order": e'' + 2 zeta w_n e' + w_n^2 e = w, w_n = 2 pi corner_hz. This is the shape
    of a Kalman filter's error: an EKF fusing GNSS position into an inertial double integrator
    has second-order error dynamics (zeta = 1/sqrt(2) for the steady-state filter of a double
    integrator), so its error is smooth: a flat autocorrelation at short lags, and a spectrum that
    falls as 1/f^4 above the corner where a first order's falls as 1/f^2. zeta = 1 is
    white noise through two identical first-order stages of tau = 1 / w_n. The state (e, e' / w_n)
    is sampled exactly: x_k+1 = Phi x_k + L n_k, Phi = exp(A dt), L L^T = P - Phi P Phi^T with P
    the stationary covariance (identity in these units), so the RMS is sigma at every step.
  The velocity estimate is true by default. With velocity_error = "coupled" it carries the error
  that the position's error is the filtered integral of, as in the EKF: the estimate's position
  integrates its velocity and is pulled towards GNSS at a rate k per axis, so
  e_p' = e_v - k e_p, i.e. e_v = e_p' + k e_p (e_p' is the second order's own state, exact).
  PX4 SIH's recorded velocity error follows this with k ~ 1.17 /s horizontally and 0.43 /s
  vertically (sim/estimate_velocity.py fits it; 79 to 95 % of its mean square): it is off by
  0.1 to 0.3 m/s RMS, and a controller that damps on it holds the position off by ~ k e_p / k1.
  What that relation leaves (~63 mm/s RMS, correlation time ~1 s) is velocity_noise_m_s: a
  first-order Gauss-Markov process per axis (velocity_noise_time_constant_s), drawn from its own
  generator so that the position's error stays the same sequence.
- ArduPilot SITL: clean sensors; its estimate trails the truth (~20 mm at 0.6 m/s), modelled as a
  pure lag of position and velocity.

The attitude and rates are reported true. Off by default (all zero): the estimate is the truth.
"""

from __future__ import annotations

import cmath
import math
import random
from collections import deque
from dataclasses import dataclass, replace

from offboard.control.linalg import ZERO3, Vec3
from sim.dynamics import PlantState


@dataclass(frozen=True)
class EstimateErrorParams:
    """RMS of the error (m) per horizontal axis and vertically, the first-order filter's time
    constant (s), the estimate's lag (s), the seed, the filter ("first-order" or "second-order")
    and the second order's corner frequency (Hz) and damping ratio; see the module docstring."""

    horizontal_m: float = 0.0
    vertical_m: float = 0.0
    time_constant_s: float = 1.0
    lag_s: float = 0.0
    seed: int = 0
    filter_kind: str = "first-order"
    corner_hz: float = 0.05
    damping: float = math.sqrt(0.5)
    velocity_error: str = "true"
    position_correction_enu_per_s: Vec3 = ZERO3
    velocity_noise_m_s: float = 0.0
    velocity_noise_time_constant_s: float = 1.0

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
            t["estimate_error_filter"],
            t["estimate_error_corner_hz"],
            t["estimate_error_damping"],
            t["estimate_velocity_error"],
            tuple(t["estimate_position_correction_per_s"]),
            t["estimate_velocity_noise_m_s"],
            t["estimate_velocity_noise_time_constant_s"],
        )


def second_order_transition(corner_hz: float, damping: float, dt_s: float) -> tuple[float, float, float, float]:
    """Phi = exp(A dt) of the second order in the units x = (e, e' / w_n), row by row (see the
    module docstring): A = w_n [[0, 1], [-1, -2 zeta]], so
    Phi = exp(-zeta w_n dt) (cos(nu dt) I + sin(nu dt) / nu (A + zeta w_n I)), nu = w_n sqrt(1 - zeta^2)
    (imaginary when zeta > 1: cosh and sinh; nu -> 0 at zeta = 1: 1 and dt)."""
    w = 2.0 * math.pi * corner_hz
    nu = w * cmath.sqrt(1.0 - damping * damping)
    x = nu * dt_s
    if abs(x) < 1e-6:
        c, s = 1.0 - (x * x).real / 2.0, dt_s * (1.0 - (x * x).real / 6.0)
    else:
        c, s = cmath.cos(x).real, (cmath.sin(x) / nu).real
    k = math.exp(-damping * w * dt_s)
    return k * (c + damping * w * s), k * w * s, -k * w * s, k * (c - damping * w * s)


def second_order_noise_gain(phi: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(L11, L21, L22) with L L^T = I - Phi Phi^T: the noise that keeps the stationary covariance I."""
    p11, p12, p21, p22 = phi
    q11 = 1.0 - p11 * p11 - p12 * p12
    q21 = -(p21 * p11 + p22 * p12)
    q22 = 1.0 - p21 * p21 - p22 * p22
    l11 = math.sqrt(max(q11, 0.0))
    l21 = q21 / l11 if l11 > 0.0 else 0.0
    return l11, l21, math.sqrt(max(q22 - l21 * l21, 0.0))


class EstimateError:
    """The error's state, advanced once per control period of dt_s by `step` (see module docstring)."""

    def __init__(self, params: EstimateErrorParams, dt_s: float):
        self.p = params
        self._rng = random.Random(params.seed)
        h, v = params.horizontal_m, params.vertical_m
        self._second = params.filter_kind == "second-order"
        if self._second:
            self._phi = second_order_transition(params.corner_hz, params.damping, dt_s)
            self._gain = second_order_noise_gain(self._phi)
            # stationary start: e / sigma and e' / (w_n sigma) independent unit normals per axis
            self._x = [(self._rng.gauss(0.0, 1.0), self._rng.gauss(0.0, 1.0)) for _ in range(3)]
            self.offset_enu_m: Vec3 = (h * self._x[0][0], h * self._x[1][0], v * self._x[2][0])
        else:
            self._a = math.exp(-dt_s / params.time_constant_s)
            self._b = math.sqrt(1.0 - self._a * self._a)
            # start in the stationary distribution: the error is there from the start, as on PX4 SIH
            self.offset_enu_m = (self._rng.gauss(0.0, h), self._rng.gauss(0.0, h), self._rng.gauss(0.0, v))
        # the velocity's own noise: a separate generator, so the position's sequence stays the same
        self._vrng = random.Random(f"velocity-{params.seed}")
        self._va = math.exp(-dt_s / params.velocity_noise_time_constant_s)
        self._vb = math.sqrt(1.0 - self._va * self._va)
        sv = params.velocity_noise_m_s
        self._v_noise: Vec3 = (self._vrng.gauss(0.0, sv), self._vrng.gauss(0.0, sv), self._vrng.gauss(0.0, sv))
        n = int(round(params.lag_s / dt_s))
        self._past: deque[tuple[Vec3, Vec3]] = deque(maxlen=n + 1)

    def step(self, pos_enu_m: Vec3, vel_enu_m_s: Vec3) -> None:
        """Advance one period; the truth of this instant enters the lag line."""
        if self._second:
            self._step_second_order()
        else:
            a, b, g, (h, v) = self._a, self._b, self._rng.gauss, (self.p.horizontal_m, self.p.vertical_m)
            e = self.offset_enu_m
            self.offset_enu_m = (a * e[0] + b * g(0.0, h), a * e[1] + b * g(0.0, h), a * e[2] + b * g(0.0, v))
        if self.p.velocity_noise_m_s > 0.0:
            va, vb, sv, n = self._va, self._vb, self.p.velocity_noise_m_s, self._v_noise
            self._v_noise = tuple(va * x + vb * self._vrng.gauss(0.0, sv) for x in n)  # type: ignore[assignment]
        self._past.append((pos_enu_m, vel_enu_m_s))

    def _step_second_order(self) -> None:
        (p11, p12, p21, p22), (l11, l21, l22), g = self._phi, self._gain, self._rng.gauss
        out = []
        for x1, x2 in self._x:
            n1, n2 = g(0.0, 1.0), g(0.0, 1.0)
            out.append((p11 * x1 + p12 * x2 + l11 * n1, p21 * x1 + p22 * x2 + l21 * n1 + l22 * n2))
        self._x = out
        h, v = self.p.horizontal_m, self.p.vertical_m
        self.offset_enu_m = (h * out[0][0], h * out[1][0], v * out[2][0])

    @property
    def velocity_error_enu_m_s(self) -> Vec3:
        """The velocity estimate's error: e_p' + k e_p (velocity_error "coupled", second order only:
        e_p' = w_n sigma x2 is its state) plus its own first-order noise (velocity_noise_m_s);
        zero without either: the velocity is true."""
        n = self._v_noise if self.p.velocity_noise_m_s > 0.0 else ZERO3
        if self.p.velocity_error != "coupled" or not self._second:
            return n
        w, k, e = 2.0 * math.pi * self.p.corner_hz, self.p.position_correction_enu_per_s, self.offset_enu_m
        sigma = (self.p.horizontal_m, self.p.horizontal_m, self.p.vertical_m)
        return tuple(w * sigma[i] * self._x[i][1] + k[i] * e[i] + n[i] for i in range(3))  # type: ignore[return-value]

    def apply(self, truth: PlantState) -> PlantState:
        """The estimate of this instant: the truth lag_s ago (its oldest in the line), plus the error
        (the velocity's: velocity_error_enu_m_s)."""
        pos, vel = self._past[0] if self._past else (truth.pos_enu_m, truth.vel_enu_m_s)
        e = self.offset_enu_m if self.p.horizontal_m > 0.0 or self.p.vertical_m > 0.0 else ZERO3
        ev = self.velocity_error_enu_m_s
        if ev != ZERO3:
            vel = (vel[0] + ev[0], vel[1] + ev[1], vel[2] + ev[2])
        return replace(truth, pos_enu_m=(pos[0] + e[0], pos[1] + e[1], pos[2] + e[2]), vel_enu_m_s=vel)
