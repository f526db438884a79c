"""The outer loop with the autopilot's attitude loop in it: a predictor over its delay, a
backstepping step through its lag, and the body-rate feed-forward of the commanded attitude.

Why. An autopilot flying our SET_ATTITUDE_TARGET does not produce the commanded thrust vector at
once. `offboard identify` fits, per roll/pitch axis, a delay tau and a first-order lag T (PX4 SIH
as the runner sees it: 100 ms + 150 ms; ArduPilot SITL: 30 ms + 130 ms), and a delay and lag of
the thrust. For small tilt the thrust acceleration the vehicle gets, a (world ENU, m/s^2, thrust
per unit mass), follows the one we command, u, per world axis i as

    T_i da_i/dt = u_i(t - tau_i) - a_i          (x, y: the attitude channel; z: the thrust's)

and the law's translational model (`position`) becomes ddot(zeta) = a - g e3 - (A/m) dot(zeta)
+ Delta, with a no longer equal to the law's command.

Delay: a predictor (Smith's idea, with the law's own model). At the measurement time t the
commands of [t - tau, t) are already on their way and act over [t, t + tau); integrating the model
over that window from the measured state gives zeta_p, dot(zeta_p) and a_p at t + tau, the instant
from which the command computed now acts. The law is evaluated there, against the reference at
t + tau (per axis: x and y at the attitude channel's delay, z at the thrust's). A model error
enters only through tau seconds of integration (0.1 m/s^2 of unmodelled acceleration moves the
prediction by 0.5 mm over 100 ms) and the measurement re-anchors it every cycle, so it cannot
drift. The disturbance estimate d_hat is part of the model, so what the law has learnt is used.
Where the prediction leaves the bounds' domain it is held just inside it (the barrier then asks
for its largest correction); a measured state outside the domain is the fault it always was.

Lag: with the law's thrust acceleration a_des (its accel_cmd: gravity, drag and d_hat included)
the law's velocity error gets the extra term dot(eps2) = (the law's nominal dynamics) + eps3,
eps3 = a - a_des. One more backstepping step, V3 = V2 + eps3'eps3 / 2 (weighted by 1 s^2 so that
the units add up):

    dot(V3) = dot(V2)_nominal + eps2'eps3 + eps3'((u - a)/T - dot(a_des))

and the command

    u = a + T (dot(a_des) - eps2 - K3 eps3),   K3 = lag_gain / T

leave dot(V3) = dot(V2)_nominal - eps3'K3 eps3: the law's Lyapunov argument holds with the lag in
the loop, a_p standing in for a (the model is driven by exactly what was sent, so its only error
is the identification's). With lag_gain = 1: u = a_des + T dot(a_des) - T eps2, the first-order
lag's inverse applied to a_des. dot(a_des) is the law's derivative along the model's trajectory,
by a central difference of the pure law over +-h (the state moved by its predicted velocity and
acceleration, the reference by h): it holds the reference's jerk and the law's own derivative, and
differences no measurement, so it amplifies no noise beyond the law's own velocity feedback; the
disturbance estimate's own rate (-gamma eps2) is added (it moves a_des too), the robust term's is
left out (a smoothed sign: its derivative is a spike at each zero crossing of eps2).

Feed-forward: the body rate of the commanded attitude R_d(u, psi_d), omega = vee(R_d' dR_d/dt),
with dR_d/dt from R_d at u +- h du/dt and psi_d +- h dpsi_d/dt, in the commanded body frame FLU.
du/dt is the reference's part only: its jerk and the drag term's rate (differential flatness).
The law's own derivative along the model's trajectory was tried there first and is wrong for this
use: an autopilot that integrates the rate it is sent (ArduPilot) turns any difference between the
model's trajectory and the vehicle's into attitude, and at the compensated presets' gains that
closed a loop that limit-cycled (about 0.6 Hz, 80 mm in hover on the simulated ArduPilot).
ArduPilot adds the rate to its attitude target's (AC_AttitudeControl::input_quaternion), so it
removes ArduPilot's input-shaping lag for the reference's motion: use it there instead of
inverting the lag, not with it (both would lead twice); the config then models no lag behind the
delay. PX4 ignores roll and pitch rates when an attitude is given (mavlink_receiver.cpp copies only
the yaw rate), so on PX4 the lag is inverted here.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

from offboard.control.barrier import OutOfBoundsError
from offboard.control.linalg import Vec3, mat_T_mul, vee
from offboard.control.outer_loop import (
    Method,
    OuterDiagnostics,
    OuterParams,
    advance_adaptive,
    command_from_accel,
    position_law,
)
from offboard.control.position import PositionAdaptiveState, PositionLawOutput
from offboard.control.thrust_attitude import limit_thrust_vector, rotation_from_thrust_and_yaw
from offboard.control.types import AttitudeThrustCommand, ReferenceSample, TranslationalState

# the reference at a flight time, s
ReferenceAt = Callable[[float], ReferenceSample]

# how far inside the bounds' domain a prediction that left it is held, as a share of the width
_INSIDE_SHARE = 1e-3


@dataclass(frozen=True, slots=True)
class ChannelLag:
    """One channel of the autopilot seen from the outer loop: a pure delay and a first-order lag
    (s). time_constant_s = 0: no lag to invert."""

    delay_s: float = 0.0
    time_constant_s: float = 0.0


@dataclass(frozen=True, slots=True)
class CompensationParams:
    """horizontal: the roll/pitch channel (x, y); vertical: the thrust channel (z).
    predict_delay: evaluate the law on the predicted state; invert_lag: the backstepping step
    through the lag (K3 = lag_gain / T); rate_feedforward: send the commanded attitude's body rate.
    observer_time_constant_s: of the observer of the acceleration the model does not explain.
    velocity_crossover_s: T of the complementary filter of the velocity (0 = off; see
    `VelocityConsistency`).
    derivative_step_s: h of the central differences; max_substep_s: the predictor's RK4 step."""

    horizontal: ChannelLag
    vertical: ChannelLag
    predict_delay: bool = True
    invert_lag: bool = True
    rate_feedforward: bool = False
    lag_gain: float = 1.0
    observer_time_constant_s: float = 0.5
    velocity_crossover_s: float = 0.0
    derivative_step_s: float = 0.005
    max_substep_s: float = 0.005

    def channel(self, axis: int) -> ChannelLag:
        return self.vertical if axis == 2 else self.horizontal

    @property
    def longest_delay_s(self) -> float:
        return max(self.horizontal.delay_s, self.vertical.delay_s)


@dataclass(frozen=True, slots=True)
class Prediction:
    """The model's state at the instant the next command acts (per axis: t + that axis's delay):
    position, velocity (ENU, m, m/s) and the thrust acceleration a (m/s^2)."""

    pos_enu_m: Vec3
    vel_enu_m_s: Vec3
    thrust_accel_enu_m_s2: Vec3


class AutopilotModel:
    """The commands sent, and the model's thrust acceleration a driven by them (module docstring).
    Times are the measurement times of the states the commands were computed from (the flight
    clock): a command computed from the state of t acts from t + delay, which is how `offboard
    identify` measures the delay (from our command to the attitude telemetry we receive)."""

    def __init__(self, params: CompensationParams, t_s: float, accel_enu_m_s2: Vec3):
        self.p = params
        self.reset(t_s, accel_enu_m_s2)

    def reset(self, t_s: float, accel_enu_m_s2: Vec3) -> None:
        """Start steady: every past command and the model's a equal to accel_enu_m_s2."""
        self.t_s = t_s
        self.accel = accel_enu_m_s2
        self.sent: deque[tuple[float, Vec3]] = deque([(-math.inf, accel_enu_m_s2)])

    def record(self, t_s: float, accel_enu_m_s2: Vec3) -> None:
        """The thrust acceleration commanded from the state of t_s (after the limits)."""
        self.sent.append((t_s, accel_enu_m_s2))
        horizon = t_s - self.p.longest_delay_s - 1.0
        while len(self.sent) > 2 and self.sent[1][0] < horizon:
            self.sent.popleft()

    def command_at(self, axis: int, t_s: float) -> float:
        """The command axis `axis` receives at t_s: the one sent `delay` earlier (held)."""
        s = t_s - self.p.channel(axis).delay_s
        value = self.sent[0][1][axis]
        for t_sent, u in self.sent:
            if t_sent > s:
                break
            value = u[axis]
        return value

    def segment_command(self, axis: int, s0: float, s1: float) -> float:
        """The command held over the segment [s0, s1) between two breakpoints: the one at s0."""
        return self.command_at(axis, s0)

    def breakpoints(self, axis: int, t0: float, t1: float) -> list[float]:
        """t0, the instants in (t0, t1) where the axis's delayed command changes, t1."""
        d = self.p.channel(axis).delay_s
        return [t0] + [t + d for t, _ in self.sent if t0 < t + d < t1] + [t1]

    def advance(self, t_s: float) -> None:
        """Move the model's a to t_s (exactly: the input is held between breakpoints)."""
        if t_s <= self.t_s:
            return
        a = list(self.accel)
        for i in range(3):
            tau = self.p.channel(i).time_constant_s
            pts = self.breakpoints(i, self.t_s, t_s)
            for s0, s1 in zip(pts, pts[1:]):
                u = self.segment_command(i, s0, s1)
                a[i] = u if tau <= 0.0 else u + (a[i] - u) * math.exp(-(s1 - s0) / tau)
        self.accel, self.t_s = (a[0], a[1], a[2]), t_s

    def predict(self, state: TranslationalState, params: OuterParams, bias_m_s2: Vec3, horizons_s: Vec3) -> Prediction:
        """The state at t + horizon per axis, from the measured state at the model's time, with
        the acceleration the model does not explain (bias_m_s2: d_hat and the observer's)."""
        pos, vel, acc = [0.0] * 3, [0.0] * 3, [0.0] * 3
        m = params.model
        for i in range(3):
            c = m.drag_kg_s[i] / m.mass_kg
            g = m.gravity_m_s2 if i == 2 else 0.0
            d = bias_m_s2[i]
            tau = self.p.channel(i).time_constant_s
            x = (state.pos_enu_m[i], state.vel_enu_m_s[i], self.accel[i])
            pts = self.breakpoints(i, self.t_s, self.t_s + horizons_s[i])
            for s0, s1 in zip(pts, pts[1:]):
                x = _integrate_axis(x, self.segment_command(i, s0, s1), tau, c, d - g, s1 - s0, self.p.max_substep_s)
            pos[i], vel[i], acc[i] = x
        return Prediction((pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2]), (acc[0], acc[1], acc[2]))


def _integrate_axis(
    x: tuple[float, float, float], u: float, tau: float, c: float, bias: float, span: float, max_step: float
) -> tuple[float, float, float]:
    """RK4 of p' = v, v' = a - c v + bias, a' = (u - a)/tau (a = u when tau = 0) over span."""
    if span <= 0.0:
        return x
    n = max(1, math.ceil(span / max_step))
    h = span / n

    def f(p: float, v: float, a: float) -> tuple[float, float, float]:
        return v, a - c * v + bias, (0.0 if tau <= 0.0 else (u - a) / tau)

    p, v, a = x
    if tau <= 0.0:
        a = u
    for _ in range(n):
        k1 = f(p, v, a)
        k2 = f(p + 0.5 * h * k1[0], v + 0.5 * h * k1[1], a + 0.5 * h * k1[2])
        k3 = f(p + 0.5 * h * k2[0], v + 0.5 * h * k2[1], a + 0.5 * h * k2[2])
        k4 = f(p + h * k3[0], v + h * k3[1], a + h * k3[2])
        p += h * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]) / 6.0
        v += h * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]) / 6.0
        a += h * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]) / 6.0
    return p, v, a


def _mixed_reference(reference_at: ReferenceAt, times_s: Vec3) -> ReferenceSample:
    """The reference with axis i sampled at times_s[i] (the law is per axis); yaw at x's time."""
    rx = reference_at(times_s[0])
    ry = rx if times_s[1] == times_s[0] else reference_at(times_s[1])
    rz = rx if times_s[2] == times_s[0] else reference_at(times_s[2])
    return replace(
        rx,
        pos_enu_m=(rx.pos_enu_m[0], ry.pos_enu_m[1], rz.pos_enu_m[2]),
        vel_enu_m_s=(rx.vel_enu_m_s[0], ry.vel_enu_m_s[1], rz.vel_enu_m_s[2]),
        acc_enu_m_s2=(rx.acc_enu_m_s2[0], ry.acc_enu_m_s2[1], rz.acc_enu_m_s2[2]),
    )


def _inside(pos_enu_m: Vec3, params: OuterParams) -> Vec3:
    """pos held inside the bounds' open domain (Methods 1 and 2; PD has no domain)."""
    if params.method is Method.PD:
        return pos_enu_m
    out = list(pos_enu_m)
    for i, b in enumerate(params.bounds.axes()):
        margin = _INSIDE_SHARE * (b.upper - b.lower)
        out[i] = min(max(out[i], b.lower + margin), b.upper - margin)
    return (out[0], out[1], out[2])


class VelocityConsistency:
    """The velocity the law damps on, made consistent with the position estimate it tracks: a
    complementary filter, v_used = v - LPF_T(v - dp/dt), i.e. the position estimate's derivative
    below about 1/(2 pi T) and the autopilot's velocity above.

    An autopilot's estimator can report a velocity whose error is not the derivative of its
    position's error. ArduPilot SITL's EKF3: a constant +11, -16 mm/s (a law that damps on it holds
    the position off by -bias / k1). PX4 SIH's EKF2: e_v = de_p/dt + k e_p with k ~ 1.2 /s (its
    position is pulled towards GNSS at that rate): a velocity 0.1 to 0.8 m/s off that moves with the
    position's wander, and the recorded flight's 347 mm came from damping on it (docs/howto/vehicle-prediction.md, "A
    simulated vehicle that predicts real flights"). Either way v - dp/dt is the part to remove; the
    position's derivative is noisy from sample to sample, so it is low-passed over T, and what the
    autopilot's velocity says faster than that passes unchanged (a real change of velocity is in
    both terms)."""

    def __init__(self, time_constant_s: float):
        self.T = time_constant_s
        self.bias_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
        self._previous: tuple[float, Vec3] | None = None

    def reset(self) -> None:
        self.bias_enu_m_s, self._previous = (0.0, 0.0, 0.0), None

    def correct(self, t_s: float, state: TranslationalState) -> TranslationalState:
        prev, self._previous = self._previous, (t_s, state.pos_enu_m)
        if prev is not None and t_s > prev[0]:
            dt = t_s - prev[0]
            k = min(1.0, dt / self.T)
            b, p0, p, v = self.bias_enu_m_s, prev[1], state.pos_enu_m, state.vel_enu_m_s
            self.bias_enu_m_s = tuple(  # type: ignore[assignment]
                b[i] + k * ((v[i] - (p[i] - p0[i]) / dt) - b[i]) for i in range(3)
            )
        b = self.bias_enu_m_s
        v = state.vel_enu_m_s
        return TranslationalState(state.pos_enu_m, (v[0] - b[0], v[1] - b[1], v[2] - b[2]))


class CompensatedOuterLoop:
    """The outer loop with the compensation of the module docstring; `step` is `outer_step` with
    the flight time and the reference as a function of it. With `active` False (the take-off and
    transfer, where the ground holds the vehicle and no prediction is meaningful) it is
    `outer_step` exactly (on the velocity of `VelocityConsistency` when velocity_crossover_s > 0),
    and it still records what it sends, so that the model is full when compensation starts."""

    def __init__(self, params: CompensationParams, t_s: float = 0.0, hover_accel_enu_m_s2: Vec3 = (0.0, 0.0, 9.80665)):
        self.p = params
        self.model = AutopilotModel(params, t_s, hover_accel_enu_m_s2)
        self.reset(t_s, hover_accel_enu_m_s2)

    def reset(self, t_s: float, accel_enu_m_s2: Vec3) -> None:
        self.model.reset(t_s, accel_enu_m_s2)
        T = self.p.velocity_crossover_s
        self.velocity = VelocityConsistency(T) if T > 0.0 else None
        self.last_prediction: Prediction | None = None
        self.observed_bias_m_s2: Vec3 = (0.0, 0.0, 0.0)
        self._previous: tuple[float, TranslationalState, Vec3] | None = None  # t, state, model's a

    def _observe(self, t_s: float, state: TranslationalState, params: OuterParams, d_hat: Vec3) -> Vec3:
        """The acceleration the model does not explain, b: the model flown from the previous
        state over one period predicts a velocity; b moves towards the velocity innovation per
        period with the time constant observer_time_constant_s (a first-order disturbance
        observer: d/dt b = ((v - v_model)/dt - b)/T_b, with v_model from the previous b). Without
        it, an unexplained force (a hover-thrust error the law's d_hat does not learn: the paper's
        law has none) would make the model predict motion where the vehicle is at rest, and the
        lead would act on that."""
        prev, self._previous = self._previous, (t_s, state, self.model.accel)
        b = self.observed_bias_m_s2
        if prev is None or t_s <= prev[0]:
            return b
        t0, st0, a0 = prev
        span = t_s - t0
        now_t, now_a = self.model.t_s, self.model.accel
        self.model.t_s, self.model.accel = t0, a0
        bias = (d_hat[0] + b[0], d_hat[1] + b[1], d_hat[2] + b[2])
        v_model = self.model.predict(st0, params, bias, (span, span, span)).vel_enu_m_s
        self.model.t_s, self.model.accel = now_t, now_a
        k = min(1.0, span / self.p.observer_time_constant_s)
        self.observed_bias_m_s2 = tuple(  # type: ignore[assignment]
            b[i] + k * (state.vel_enu_m_s[i] - v_model[i]) / span for i in range(3)
        )
        return self.observed_bias_m_s2

    def step(
        self,
        t_s: float,
        state: TranslationalState,
        reference_at: ReferenceAt,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
        active: bool = True,
    ) -> tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics]:
        if params.method is not Method.PD:
            for i, axis in enumerate(params.bounds.axes()):
                axis.check(state.pos_enu_m[i])  # the measured state outside: the fault, as always
        if self.velocity is not None:
            state = self.velocity.correct(t_s, state)
        d_hat = adaptive.disturbance_hat_m_s2 if params.method is Method.ADAPTIVE else (0.0, 0.0, 0.0)
        b = self._observe(t_s, state, params, d_hat)
        bias = (d_hat[0] + b[0], d_hat[1] + b[1], d_hat[2] + b[2])
        self.model.advance(t_s)
        p = self.p
        ahead = active and p.predict_delay
        horizons = (p.horizontal.delay_s, p.horizontal.delay_s, p.vertical.delay_s) if ahead else (0.0, 0.0, 0.0)
        pred = self.model.predict(state, params, bias, horizons)
        self.last_prediction = pred
        times = (t_s + horizons[0], t_s + horizons[1], t_s + horizons[2])
        st_p = TranslationalState(_inside(pred.pos_enu_m, params), pred.vel_enu_m_s)
        ref = _mixed_reference(reference_at, times)
        out = position_law(st_p, ref, params, adaptive)
        accel, accel_rate = out.accel_cmd_enu_m_s2, (0.0, 0.0, 0.0)
        if active and p.invert_lag:
            accel_rate = self._law_rate(st_p, pred, reference_at, times, params, adaptive, bias)
            if params.method is Method.ADAPTIVE:  # a_des holds -d_hat, which the adaptive law moves
                r = out.disturbance_rate
                accel_rate = (accel_rate[0] - r[0], accel_rate[1] - r[1], accel_rate[2] - r[2])
        if active and p.invert_lag:
            accel = self._through_lag(out, pred, accel_rate)
        scale = adaptive.thrust_scale_hat if params.method is Method.ADAPTIVE else 1.0
        cmd, limited = command_from_accel(accel, ref, params, scale)
        if active and p.rate_feedforward:
            ff_rate = self._reference_rate(reference_at, times, params)
            cmd = replace(cmd, rate_flu_rad_s_d=self._body_rate(accel, ff_rate, ref, params, scale))
        k = scale / params.model.mass_kg  # the acceleration the sent force gives, as believed
        f = limited.thrust_enu_n
        self.model.record(t_s, (k * f[0], k * f[1], k * f[2]))
        adaptive = advance_adaptive(adaptive, out, params, limited, dt_s)
        diag = OuterDiagnostics(accel, f, limited.tilt_limited, limited.thrust_limited, out.eps1, out.eps2)
        return cmd, adaptive, diag

    def _law_rate(
        self,
        st_p: TranslationalState,
        pred: Prediction,
        reference_at: ReferenceAt,
        times: Vec3,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        bias: Vec3,
    ) -> Vec3:
        """d a_des / dt along the model's trajectory: a central difference of the law over +-h."""
        h = self.p.derivative_step_s
        m = params.model
        d = bias
        acc = tuple(
            pred.thrust_accel_enu_m_s2[i]
            - (m.gravity_m_s2 if i == 2 else 0.0)
            - m.drag_kg_s[i] / m.mass_kg * st_p.vel_enu_m_s[i]
            + d[i]
            for i in range(3)
        )
        # the robust term eta eps2 / (|eps2| + sigma) is a smoothed sign (sigma ~ 1 mm/s): its
        # derivative is a spike at every zero crossing of eps2, so the lead leaves it out
        smooth = PositionAdaptiveState(disturbance_hat_m_s2=adaptive.disturbance_hat_m_s2)
        ends = []
        for sign in (-1.0, 1.0):
            k = sign * h
            pos = tuple(st_p.pos_enu_m[i] + k * st_p.vel_enu_m_s[i] + 0.5 * k * k * acc[i] for i in range(3))
            vel = tuple(st_p.vel_enu_m_s[i] + k * acc[i] for i in range(3))
            st = TranslationalState(_inside(pos, params), vel)  # type: ignore[arg-type]
            ref = _mixed_reference(reference_at, (times[0] + k, times[1] + k, times[2] + k))
            try:
                ends.append(position_law(st, ref, params, smooth).accel_cmd_enu_m_s2)
            except OutOfBoundsError:
                return (0.0, 0.0, 0.0)  # at the domain's edge: no derivative, no lead
        lo, hi = ends
        return ((hi[0] - lo[0]) / (2 * h), (hi[1] - lo[1]) / (2 * h), (hi[2] - lo[2]) / (2 * h))

    def _reference_rate(self, reference_at: ReferenceAt, times: Vec3, params: OuterParams) -> Vec3:
        """d/dt of the reference's part of a_des, a_ref + g e3 + (A/m) v_ref: its jerk plus the
        drag term's rate, by a central difference of the (analytic) reference."""
        h = self.p.derivative_step_s
        m = params.model
        lo = _mixed_reference(reference_at, (times[0] - h, times[1] - h, times[2] - h))
        hi = _mixed_reference(reference_at, (times[0] + h, times[1] + h, times[2] + h))
        return tuple(  # type: ignore[return-value]
            (hi.acc_enu_m_s2[i] - lo.acc_enu_m_s2[i]
             + m.drag_kg_s[i] / m.mass_kg * (hi.vel_enu_m_s[i] - lo.vel_enu_m_s[i])) / (2 * h)
            for i in range(3)
        )  # fmt: skip

    def _through_lag(self, out: PositionLawOutput, pred: Prediction, accel_rate: Vec3) -> Vec3:
        """u = a + T (dot(a_des) - eps2 - K3 (a - a_des)) per axis (module docstring)."""
        u = [0.0, 0.0, 0.0]
        for i in range(3):
            tau = self.p.channel(i).time_constant_s
            a, a_des = pred.thrust_accel_enu_m_s2[i], out.accel_cmd_enu_m_s2[i]
            if tau <= 0.0:
                u[i] = a_des
                continue
            k3 = self.p.lag_gain / tau
            u[i] = a + tau * (accel_rate[i] - out.eps2[i] - k3 * (a - a_des))
        return (u[0], u[1], u[2])

    def _body_rate(
        self, accel: Vec3, accel_rate: Vec3, ref: ReferenceSample, params: OuterParams, scale: float
    ) -> Vec3:
        """omega = vee(R_d' dR_d/dt), FLU, from R_d at the (limited) thrust vector +- h its rate."""
        h = self.p.derivative_step_s
        rots = []
        for k in (-h, h):
            f = tuple(params.model.mass_kg / scale * (accel[i] + k * accel_rate[i]) for i in range(3))
            lim = limit_thrust_vector(f, params.limits).thrust_enu_n  # type: ignore[arg-type]
            n = math.sqrt(lim[0] ** 2 + lim[1] ** 2 + lim[2] ** 2)
            b3 = (lim[0] / n, lim[1] / n, lim[2] / n)
            rots.append(rotation_from_thrust_and_yaw(b3, ref.yaw_enu_rad + k * ref.yaw_rate_rad_s))
        M = mat_T_mul(rots[0], rots[1])  # R(-h)' R(+h) = I + 2h hat(omega) + O(h^2)
        w = vee(tuple(0.5 * (M[k] - M[3 * (k % 3) + k // 3]) for k in range(9)))  # type: ignore[arg-type]
        return (w[0] / (2 * h), w[1] / (2 * h), w[2] / (2 * h))
