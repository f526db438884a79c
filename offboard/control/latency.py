"""The outer loop with the link's latency in it: the law evaluated on the state predicted for the
instant its command acts, from a sample of known age.

Why. The law (`position`) is the paper's: it takes the state of the instant it commands. Over a
link it gets a sample a seconds old (the vehicle's timestamp against its clock now: the telemetry's
latency, our own cycle's phase, a lost or late datagram), and its command reaches the vehicle tau_s
later (the setpoint's own delay). The plain law treats that state as the present one: at 100 Hz
two periods of age still hold issue 10's envelope, five lose 78 % of its flights (docs/results/envelope.md, "The
envelope"), and the in-process loop, which takes the reference now, tracks it v_d (a + tau_s)
behind. Here the law is given the state predicted for the instant its command starts to act, s =
t + tau_s (t: now, on the vehicle's clock), from the sample of t - a, and the reference at s. The
predictor is `compensation.AutopilotModel`, the one [compensation] flies over the autopilot's
delay, with the setpoint's delay added to each channel's and no lag inversion; per world axis

    p' = v,   v' = a_thr - (A/m) v - g e3 + b,   a_thr = u(t - tau_s - tau_i) through a lag T_i

u the thrust acceleration the law sent (after the limits, from the law's mass and thrust scale,
times s_hat below), tau_i and T_i the inner loop's delay and lag (`config`: the identified ones,
or the paper's attitude law by its first two moments, 14 + 12.5 ms for `best`; its single 27 ms
lag, which the margin uses, left a predictor over 50 ms oscillating near a bound). The commands
sent since the sample are replayed over [t - a, s) exactly (held between their breakpoints, RK4
within). With a = tau_s = 0 the horizon is empty, the prediction is the sample itself and the step
is `outer_step` bit for bit.

The observer (b, s_hat). What the model does not explain is learnt from the samples themselves:
each new sample is compared with the model flown from the one before it, and the velocity
innovation per second moves, by span / observer_time_constant_s of it, an additive b on x and y
and, on z, the thrust effectiveness s_hat (the vehicle's thrust acceleration per unit of the
model's, what PX4's hover-thrust estimator learns; the commands are recorded times s_hat, so it
corrects every axis's response). z's unexplained acceleration is read as s_hat: a vertical force
is then a thrust-effectiveness error of its share of the hover thrust (4 % for the envelope's
largest), which is what a predictor can tolerate; a mass 30 % below the model's is a loop gain
1.43 times the model's, and the linearized loop with a predictor over 50 ms loses stability near
the bound at 1.79 (issue 10's lightest vehicle) where the delay-free one does not.

Why the law's own d_hat is not in the prediction. With b = d_hat, the prediction's velocity
error is h (Delta - d_hat) over the horizon h, the law's update dot(d_hat) = gamma eps2 reads it,
and (eps2, d_tilde) go from dot(eps2) = -K2 eps2 + d_tilde, dot(d_tilde) = -gamma eps2 (trace
-K2) to a trace of -(K2 - gamma h): the `best` gains (gamma = 200, K2 = 10) lose all damping at h
= 50 ms, and did oscillate at 20 ms. b, learnt from the samples, does not depend on d_hat: the
commands hold -d_hat, and the model replays them.

Late and reordered samples. Time never moves back: the loop keeps the newest sample it has used
(by the vehicle's timestamp) and predicts from it; a sample older than that one is not used as the
state (the newer one, flown forward by the model, says more about the present), it is counted
(`older_samples`) and observed from the newest kept sample before it: it only improves b and
s_hat. A sample that is merely late is used with its true age. A lost sample costs a horizon one
period longer, not a command computed from a state one period stale.

The Lyapunov argument with the prediction (what is proved). Index the hold periods by the instant
s_k = t_k + tau_s at which command k starts to act; the vehicle holds u_k over [s_k, s_{k+1}).

1. An exact prediction turns the delayed loop into the delay-free one. If z_hat(s_k) = z(s_k),
   then u_k = kappa(z(s_k), s_k): the plain law evaluated on the state at the start of its own
   hold period, which is the loop `position` and `barrier_margin` analyse with no latency at all.
   Its V = eps1'eps1/2 + c (eps2'eps2/2 + adaptive terms) and every step of its proof hold
   unchanged along z(s_k); the latency only shifts the loop by tau_s on the reference's clock.

2. The prediction error. Over the horizon h = a + tau_s the model misses the acceleration it does
   not explain, w = (the vehicle's acceleration) - (the model's): the disturbance's change since
   b learnt it, the thrust effectiveness beyond s_hat times the command, the inner loop's
   departure from its delay and lag, a lost setpoint the model believes delivered, an error in
   the age itself (TIMESYNC's: half the round trip's asymmetry, times the velocity). Per axis,
   with |w| <= w_max over the horizon and drag c = A/m >= 0,

       |dv| <= w_max (1 - e^(-c h)) / c <= w_max h,     |dp| <= w_max h^2 / 2,

   and nothing else: the model is driven by exactly the commands sent and re-anchored on every
   new sample, so the error cannot accumulate beyond one horizon.

3. What it does to V. The law applies a_cmd(z_hat) = a_cmd(z) + D with, per axis, |D| <= Lp |dp|
   + Lv |dv| (the law's Lipschitz constants on the sublevel set of V where the vehicle is:
   linearized about the reference, Lp = K1 K2 + H^2 / c, Lv = K1 + K2). dot(eps2) gains -D, so

       dot(V) <= -K1 eps1^2 - c K2 eps2^2 + c |eps2| D_max + c sigma sum eta
              <= -K1 eps1^2 - (c K2 / 2) eps2^2 + c D_max^2 / (2 K2) + c sigma sum eta     (Young)

   with D_max = w_max (Lp h^2 / 2 + Lv h): uniform ultimate boundedness, the residual set grown
   by c D_max^2 / (2 K2) per axis. V bounded keeps xi bounded, so the bound holds, as long as the
   vehicle stays in the sublevel set where Lp and Lv were taken. That last condition is where the
   proof is local: near a bound H, hence Lp and D_max, grow like 1/D^2.

4. The sampled loop (`barrier_margin.disturbance_gains` with predicted_s): linearized as the
   margin's loop is, with an exact model and a disturbance d the prediction cannot see, x_{k+1} =
   (Phi - Gamma K) x_k + Gamma K delta_k + b d_k with delta_k = sum_{j=1..N} Phi^(j-1) b d_(k-j),
   N = h / dt: the closed loop's eigenvalues are the delay-free loop's (and N at 0), so its
   stability margin is the delay-free one, and the disturbance reaches the error through that
   finite filter, whose l1 gain the margin sums exactly. The margin with the worst expected age
   (`latency.worst_age_s`) is that analysis; a flight that measures an older sample takes the
   failsafe action instead of flying outside it.

What is only measured: the nonlinear law along an excursion (H varies), the observer's transient
(b and s_hat start at 0 and 1), a thrust-effectiveness error beyond what s_hat has learnt (a gain
error, not a bounded disturbance), lost setpoints, an age that is not a whole number of periods,
the inner loop's true response against its delay and lag, and the clock offset's error: the
campaign (README, "The envelope, with the link's age in the law") and tests/hostile/test_latency.py.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from offboard.control.compensation import (
    AutopilotModel,
    ChannelLag,
    CompensationParams,
    Prediction,
    ReferenceAt,
    _inside,
)
from offboard.control.linalg import Vec3
from offboard.control.outer_loop import (
    Method,
    OuterDiagnostics,
    OuterParams,
    advance_adaptive,
    command_from_accel,
    position_law,
)
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import AttitudeThrustCommand, TranslationalState

# how far back the samples used are kept, s: an older sample that arrives later is observed from
# the newest kept sample before it (a reordering link delays by a few telemetry periods)
ANCHOR_HISTORY_S = 0.5
# the observer's thrust effectiveness: learnt only while the model's vertical thrust acceleration
# is above this (m/s^2; a quarter g: near zero thrust the ratio means nothing), and held in range
THRUST_SCALE_MIN_ACCEL_M_S2 = 2.5
THRUST_SCALE_RANGE = (0.25, 4.0)


@dataclass(frozen=True, slots=True)
class LatencyParams:
    """[latency]: aware (predict over the sample's age and the setpoint's delay); worst_age_s: the
    largest sample age the barrier's margin is computed for and a flight tolerates (older: the
    configured safe action); setpoint_delay_s: our setpoint's delay to the vehicle, s (predicted
    over; the margin's delay line too); horizontal / vertical: the inner loop the predictor models
    as `ChannelLag`s (their delay the autopilot's own, which the predictor replays but does not
    look beyond: that is [compensation]'s); observer_time_constant_s: of the observer of b and
    s_hat; max_substep_s: the predictor's RK4 step, s."""

    aware: bool = False
    worst_age_s: float = 0.05
    setpoint_delay_s: float = 0.0
    horizontal: ChannelLag = ChannelLag()
    vertical: ChannelLag = ChannelLag()
    observer_time_constant_s: float = 0.2
    max_substep_s: float = 0.005

    def model_params(self) -> CompensationParams:
        """The predictor's model: each channel the inner loop's delay and lag, behind the setpoint's
        own delay."""
        d = self.setpoint_delay_s
        h, v = self.horizontal, self.vertical
        return CompensationParams(
            ChannelLag(d + h.delay_s, h.time_constant_s),
            ChannelLag(d + v.delay_s, v.time_constant_s),
            predict_delay=True,
            invert_lag=False,
            max_substep_s=self.max_substep_s,
        )


class _CommandReplay(AutopilotModel):
    """AutopilotModel, reading the command held over a segment at its middle: a breakpoint is a
    command's send time plus the delay, and (t + d) - d is not always t in floating point, so the
    command read at the breakpoint itself can be the one before it (a whole period of the wrong
    command replayed)."""

    def segment_command(self, axis: int, s0: float, s1: float) -> float:
        return self.command_at(axis, 0.5 * (s0 + s1))


class LatencyAwareOuterLoop:
    """`outer_step` on the state predicted for the instant the command acts (module docstring).

    step(now_s, sampled_s, state, reference_at, params, adaptive, dt_s): now_s the time at which
    the command is sent and sampled_s the sample's timestamp, both on one clock (the flight's: the
    vehicle's, through TIMESYNC on a real link); reference_at(t) the reference at flight time t."""

    def __init__(self, params: LatencyParams, hover_accel_enu_m_s2: Vec3 = (0.0, 0.0, 9.80665)):
        self.p = params
        self.hover = hover_accel_enu_m_s2
        self.model = _CommandReplay(params.model_params(), 0.0, hover_accel_enu_m_s2)
        self.reset()

    def reset(self) -> None:
        """Forget every sample and command (a new flight clock): the model starts steady at hover
        from the next sample."""
        # the samples used, newest last, each with the model's thrust acceleration at its time
        self._anchors: deque[tuple[float, TranslationalState, Vec3]] = deque()
        self.older_samples = 0  # samples older than the newest used: observed, not used as the state
        self.observed_bias_m_s2: Vec3 = (0.0, 0.0, 0.0)
        self.thrust_scale_hat = 1.0  # the vehicle's thrust acceleration per unit of the model's
        self.last_prediction: Prediction | None = None
        self.last_horizon_s = 0.0

    def _observe(self, anchor: tuple[float, TranslationalState, Vec3], t_s: float, st: TranslationalState,
                 params: OuterParams) -> None:  # fmt: skip
        """The acceleration the model does not explain, from one more sample: the model flown from
        `anchor` (a sample before it, with the model's acceleration then) to t_s predicts a
        velocity, and the innovation per second r moves the observer's estimates by k = span /
        observer_time_constant_s of it (a first-order observer; at most the whole innovation):

        - z: the thrust effectiveness s_hat (the vehicle's thrust acceleration per unit of the
          model's, as PX4's hover-thrust estimator learns it): s_hat *= 1 + k r_z / a_z, a_z the
          model's thrust acceleration; the commands are recorded scaled by it, so it corrects
          every axis's response to the commands (a vehicle 30 % lighter than the law's model
          answers 1.43 times what the model predicts, which a predictor over 50 ms turns into
          an oscillation near a bound, see the module docstring);
        - x, y: an additive b += k r (what a force disturbance and the rest leave).

        The commands alone drive the model (they hold the law's -d_hat), so these estimate the
        vehicle's own response; the law's d_hat is not in the prediction (module docstring: it
        would close a loop of gain gamma h around the disturbance estimate)."""
        t0, st0, a0 = anchor
        span = t_s - t0
        b = self.observed_bias_m_s2
        model = self.model
        now_t, now_a = model.t_s, model.accel
        model.t_s, model.accel = t0, a0
        v_model = model.predict(st0, params, b, (span, span, span)).vel_enu_m_s
        model.t_s, model.accel = now_t, now_a
        k = min(1.0, span / self.p.observer_time_constant_s)
        v = st.vel_enu_m_s
        self.observed_bias_m_s2 = (b[0] + k * (v[0] - v_model[0]) / span, b[1] + k * (v[1] - v_model[1]) / span, 0.0)
        a_z = now_a[2]
        if a_z > THRUST_SCALE_MIN_ACCEL_M_S2:
            s_hat = self.thrust_scale_hat * (1.0 + k * (v[2] - v_model[2]) / span / a_z)
            self.thrust_scale_hat = min(THRUST_SCALE_RANGE[1], max(THRUST_SCALE_RANGE[0], s_hat))

    def _sample(
        self, sampled_s: float, state: TranslationalState, params: OuterParams
    ) -> tuple[float, TranslationalState]:
        """The newest sample so far (time never moves back); a new one is observed from the one
        before it, an older one from the newest sample before it (it improves b, nothing else);
        the first one starts the model steady at hover."""
        anchors = self._anchors
        if not anchors:
            self.model.reset(sampled_s, self.hover)
        elif sampled_s <= anchors[-1][0]:
            if sampled_s < anchors[-1][0]:
                self.older_samples += 1
                before = [a for a in anchors if a[0] < sampled_s]
                if before:
                    self._observe(before[-1], sampled_s, state, params)
            return anchors[-1][0], anchors[-1][1]
        else:
            self.model.advance(sampled_s)
            self._observe(anchors[-1], sampled_s, state, params)
        anchors.append((sampled_s, state, self.model.accel))
        while len(anchors) > 2 and anchors[0][0] < sampled_s - ANCHOR_HISTORY_S:
            anchors.popleft()
        return sampled_s, state

    def step(
        self,
        now_s: float,
        sampled_s: float,
        state: TranslationalState,
        reference_at: ReferenceAt,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
    ) -> tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics]:
        if params.method is not Method.PD:
            for i, axis in enumerate(params.bounds.axes()):
                axis.check(state.pos_enu_m[i])  # a measured state outside: the fault, as always
        t_sample, st = self._sample(sampled_s, state, params)
        acts_s = now_s + self.p.setpoint_delay_s
        horizon = max(0.0, acts_s - t_sample)
        self.last_horizon_s = horizon
        pred = self.model.predict(st, params, self.observed_bias_m_s2, (horizon, horizon, horizon))
        self.last_prediction = pred
        st_p = st if horizon == 0.0 else TranslationalState(_inside(pred.pos_enu_m, params), pred.vel_enu_m_s)
        ref = reference_at(acts_s)
        out = position_law(st_p, ref, params, adaptive)
        scale = adaptive.thrust_scale_hat if params.method is Method.ADAPTIVE else 1.0
        cmd, limited = command_from_accel(out.accel_cmd_enu_m_s2, ref, params, scale)
        # the acceleration the sent force gives: as the law believes it, times what the observer
        # has learnt of the vehicle's thrust effectiveness
        k = self.thrust_scale_hat * scale / params.model.mass_kg
        f = limited.thrust_enu_n
        self.model.record(now_s, (k * f[0], k * f[1], k * f[2]))
        adaptive = advance_adaptive(adaptive, out, params, limited, dt_s)
        a = out.accel_cmd_enu_m_s2
        diag = OuterDiagnostics(a, f, limited.tilt_limited, limited.thrust_limited, out.eps1, out.eps2)
        return cmd, adaptive, diag
