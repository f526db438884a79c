"""The flying phases: take-off / transfer, settle, scenario. Each cycle: the phase this state puts
the flight in, the reference, the outer law, the setpoint and the cycle's record.

The flight clock is the vehicle's timestamp of the state, in both pacings: the reference is
sampled at the instant the state was measured (as in the in-process study), so that telemetry
latency and our own timing jitter do not show up as tracking error. The adaptive laws integrate
the vehicle time that elapsed between the states used (0 for the same sample twice, capped at
telemetry_max_age_s).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Protocol

from offboard.config.types import Config
from offboard.control.barrier import OutOfBoundsError
from offboard.control.compensation import CompensatedOuterLoop, ReferenceAt
from offboard.control.corridor import with_corridor
from offboard.control.latency import LatencyAwareOuterLoop
from offboard.control.linalg import Vec3
from offboard.control.outer_loop import NonFiniteCommandError, OuterDiagnostics, OuterParams, outer_step
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import AttitudeThrustCommand, ReferenceSample, TranslationalState
from offboard.conversions import frames
from offboard.conversions.thrust_model import ThrustModel
from offboard.link.position_target import InvalidPositionTargetError, PositionTargetSetpoint
from offboard.link.setpoint import (
    AttitudeSetpoint,
    InvalidSetpointError,
    ThrustRange,
    hold_setpoint,
    level_attitude_enu,
    setpoint_from_command,
)
from offboard.link.telemetry import VehicleState
from offboard.link.truth import GroundTruth
from offboard.runner.cycle import NAN3, CycleRecord
from offboard.runner.journal import Journal
from offboard.runner.monitor import FaultFound
from offboard.runner.outcome import Fault
from offboard.runner.phases import Phase
from offboard.runner.plan import FlightPlan, from_where_it_is
from offboard.runner.settings import Law, RunnerSettings

SETTLE_SPEED_M_S = 0.1
SETTLE_HOLD_S = 0.5
END_TOLERANCE_S = 1e-9

StepFn = Callable[
    [TranslationalState, ReferenceSample, OuterParams, PositionAdaptiveState, float],
    tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics],
]

# what one cycle sends: ours an attitude and thrust, the baseline a position target
Setpoint = AttitudeSetpoint | PositionTargetSetpoint


@dataclass(frozen=True)
class PhaseReference:
    """The phase's reference as a function of flight time: reference.sample(t - t0_s), its yaw
    moved by yaw_offset_rad (what in-flight estimator resets moved it by). Its parts are what the
    compiled law reads to sample it itself (offboard.kernel.law)."""

    reference: Any
    t0_s: float
    yaw_offset_rad: float

    def __call__(self, t_s: float) -> ReferenceSample:
        r = self.reference.sample(t_s - self.t0_s)
        return r if self.yaw_offset_rad == 0.0 else replace(r, yaw_enu_rad=r.yaw_enu_rad + self.yaw_offset_rad)


@dataclass(frozen=True)
class Lookahead:
    """What a producer that evaluates the law ahead of the measurement needs (the compensated
    loop, offboard.control.compensation): the flight time of the state, the phase's reference as
    a function of flight time, and whether to look ahead (not during the take-off and transfer,
    where the ground holds the vehicle)."""

    t_s: float
    reference_at: ReferenceAt
    active: bool
    now_s: float | None = None  # the flight time now, on the vehicle's clock (None: t_s, no age known)


@dataclass(frozen=True)
class Produced:
    """A producer's answer for one cycle: the setpoint, the adaptive state after it, and the
    record's fields it fills (command columns and estimates; what it leaves out stays NaN)."""

    setpoint: Setpoint
    adaptive: PositionAdaptiveState
    fields: dict[str, Any]


class SetpointProducer(Protocol):
    """Who turns the reference into the setpoint the flight streams (the one seam between our
    controller and the baseline: the phases, the failsafes and the record stay the same).
    `produce` raises OutOfBoundsError for a state outside the bounds' domain, and
    ValueError / ArithmeticError for anything that must not be sent."""

    def safe_setpoint(self, state: VehicleState, plan: FlightPlan) -> Setpoint: ...

    def start(self, t_s: float) -> None:
        """The flight clock (re)starts at t_s: forget what was sent before."""

    def produce(
        self,
        st: TranslationalState,
        ref: ReferenceSample,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
        plan: FlightPlan,
        ahead: Lookahead,
    ) -> Produced: ...

    def estimates(self, adaptive: PositionAdaptiveState) -> dict[str, Any]: ...


class AttitudeProducer:
    """Ours: the outer law's thrust vector, as SET_ATTITUDE_TARGET; with [compensation], the
    compensated loop (the autopilot's identified delay and lag in the outer loop); with [latency]
    aware = true, the latency-aware loop (offboard.control.latency: the law on the state predicted
    from the sample's time to now plus the setpoint's delay). The aware loop flies the settle and
    the scenario; during a take-off transfer (the ground may hold the vehicle, and the model knows
    no ground) the plain law flies and the aware loop starts afresh after it.

    law COMPILED: each of these laws compiled (offboard.kernel.law, the same values bit for bit);
    a step_fn other than outer_step (a test's, the fleet's separation) stays as it is."""

    def __init__(
        self,
        cfg: Config,
        thrust_model: ThrustModel,
        thrust_range: ThrustRange,
        step_fn: StepFn,
        law: Law = Law.PYTHON,
    ):
        self.cfg = cfg
        self.thrust_model = thrust_model
        self.thrust_range = thrust_range
        self.step_fn = step_fn
        comp, lat = cfg.compensation, cfg.latency
        compensated: Any = CompensatedOuterLoop
        aware: Any = LatencyAwareOuterLoop
        tilt = cfg.limits.max_tilt_rad
        self.setpoint = lambda cmd: setpoint_from_command(cmd, thrust_model, thrust_range, max_tilt_rad=tilt)
        if law is Law.COMPILED:
            from offboard.kernel import law as compiled

            compensated, aware = compiled.CompiledCompensatedLoop, compiled.CompiledLatencyAwareLoop
            if step_fn is outer_step:
                self.step_fn = compiled.CompiledOuterStep()
            self.setpoint = compiled.CompiledSetpoint(thrust_model, thrust_range, tilt)
        self.compensated = None if comp is None else compensated(comp, 0.0, self._hover_accel())
        self.aware = None if lat is None or not lat.aware else aware(lat, self._hover_accel())

    def _hover_accel(self) -> Vec3:
        return (0.0, 0.0, self.cfg.model.gravity_m_s2)

    def start(self, t_s: float) -> None:
        if self.compensated is not None:
            self.compensated.reset(t_s, self._hover_accel())
        if self.aware is not None:
            self.aware.reset()

    def safe_setpoint(self, state: VehicleState, plan: FlightPlan) -> Setpoint:
        """Level at zero thrust on the ground, else the current attitude at hover thrust."""
        if plan.landed_start:
            return hold_setpoint(level_attitude_enu(state.yaw_enu_rad), 0.0)
        return hold_setpoint(state.R_enu_from_flu, self.thrust_model.hover_thrust_norm)

    def produce(
        self,
        st: TranslationalState,
        ref: ReferenceSample,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
        plan: FlightPlan,
        ahead: Lookahead,
    ) -> Produced:
        if self.aware is not None and ahead.active:
            now = ahead.t_s if ahead.now_s is None else ahead.now_s
            cmd, adaptive, diag = self.aware.step(now, ahead.t_s, st, ahead.reference_at, params, adaptive, dt_s)
        elif self.compensated is None:
            if self.aware is not None:
                self.aware.reset()
            cmd, adaptive, diag = self.step_fn(st, ref, params, adaptive, dt_s)
        else:
            cmd, adaptive, diag = self.compensated.step(
                ahead.t_s, st, ahead.reference_at, params, adaptive, dt_s, ahead.active
            )
        sp = self.setpoint(cmd)
        return Produced(sp, adaptive, {**self._command(cmd, diag, sp), **self.estimates(adaptive)})

    def estimates(self, adaptive: PositionAdaptiveState) -> dict[str, Any]:
        out = {
            "eta_hat_m_s2": adaptive.eta_hat_m_s2,
            "disturbance_hat_m_s2": adaptive.disturbance_hat_m_s2,
            "hover_thrust_norm_hat": self.thrust_model.hover_thrust_norm / adaptive.thrust_scale_hat,
        }
        pred = None if self.compensated is None else self.compensated.last_prediction
        if self.aware is not None and self.aware.last_prediction is not None:
            pred = self.aware.last_prediction
            out["horizon_s"] = self.aware.last_horizon_s
        if pred is not None:
            out["pos_predicted_enu_m"] = pred.pos_enu_m
        return out

    @staticmethod
    def _command(cmd: AttitudeThrustCommand, diag: OuterDiagnostics, sp: AttitudeSetpoint) -> dict[str, Any]:
        return {
            "thrust_n": cmd.thrust_n,
            "tilt_limited": float(diag.tilt_limited),
            "q_wxyz_ned_frd": sp.q_wxyz_ned_frd,
            "thrust_norm": sp.thrust_norm,
            "rate_frd_rad_s": sp.rate_frd_rad_s or NAN3,
        }


@dataclass(frozen=True)
class FlightStep:
    """One flying cycle: the phase it flew in, log lines for a phase change, the setpoint to send
    (None when there is none to send), its record (made by make_record once the cycle's compute
    time is known: after the send, off the path from the state to the setpoint), whether the
    scenario is over, a fault."""

    phase: Phase
    notes: tuple[str, ...]
    setpoint: Setpoint | None
    make_record: Callable[[float], CycleRecord] | None
    finished: bool = False
    fault: FaultFound | None = None

    @property
    def record(self) -> CycleRecord | None:
        """The cycle's record, no compute time in it (None when the cycle has none)."""
        return None if self.make_record is None else self.make_record(math.nan)


class FlightControl:
    def __init__(
        self,
        cfg: Config,
        settings: RunnerSettings,
        plan: FlightPlan,
        thrust_model: ThrustModel,
        thrust_range: ThrustRange,
        step_fn: StepFn,
        journal: Journal,
        truth: GroundTruth | None = None,
        producer: SetpointProducer | None = None,
    ):
        self.cfg = cfg
        self.producer = producer or AttitudeProducer(cfg, thrust_model, thrust_range, step_fn, settings.law)
        self.truth = truth
        self.s = settings
        self.plan = plan
        self.thrust_model = thrust_model
        self.thrust_range = thrust_range
        self.step_fn = step_fn
        self.journal = journal
        self.nominal_dt_s = 1.0 / settings.rate_hz
        self.t0_s: float | None = None  # vehicle time at which the flight clock started
        self.last_t_s: float | None = None  # vehicle time of the last state used
        self._last_now_s: float | None = None  # flight time of the last cycle (the aware law's)
        self.scenario_t0_s: float | None = None  # flight time at which the scenario started
        self.adaptive = PositionAdaptiveState()
        self._settle_t0_s = 0.0
        self._settled_since_s: float | None = None
        self._sample: Callable[[PhaseReference, float], ReferenceSample] = lambda reference_at, t: reference_at(t)
        if settings.law is Law.COMPILED:
            from offboard.kernel.law import CompiledReference

            self._sample = CompiledReference()  # the same samples, from the kernel where it can

    @property
    def scenario_time_s(self) -> float | None:
        """The scenario's time of the state being flown (None before the scenario starts): what a
        producer that acts on the scenario's clock reads (the excitation of `offboard identify`)."""
        if self.scenario_t0_s is None or self.t0_s is None or self.last_t_s is None:
            return None
        return self.last_t_s - self.t0_s - self.scenario_t0_s

    def safe_setpoint(self, state: VehicleState) -> Setpoint:
        """What streams before the flight (the producer's: see AttitudeProducer, baseline)."""
        return self.producer.safe_setpoint(state, self.plan)

    def from_where_it_is(self, state: VehicleState) -> None:
        """The plan's transfer made again from the vehicle's position (after the autopilot's own
        take-off: plan.from_where_it_is), before start()."""
        self.plan = from_where_it_is(self.cfg, self.s, self.plan, state.pos_enu_m, state.yaw_enu_rad)
        self.journal.info["start_scenario_enu_m"] = list(self.plan.start_scenario_enu_m)

    def start(self, state: VehicleState) -> tuple[Phase, str]:
        """Start (or restart) the flight clock on this state: the first flying phase and its log line."""
        self.t0_s = state.t_vehicle_s
        self.last_t_s = None
        self._last_now_s = None
        self.adaptive = PositionAdaptiveState()
        self.producer.start(0.0)
        self._settled_since_s = None
        transfer = self.plan.transfer
        if transfer is not None:
            self.scenario_t0_s = None
            return Phase.TRANSFER, f"flight started: transfer to the initial position over {transfer.duration_s:.1f} s"
        self.scenario_t0_s = 0.0
        if self.plan.anchored_at_vehicle:
            # re-anchor on the state the flight starts from (the autopilot's hold drifts a little
            # during the pre-stream): the scenario starts exactly at its initial position
            self.plan = self.plan.reanchored(state.pos_enu_m)
            self.journal.info["origin_local_enu_m"] = list(self.plan.origin_enu_m)
        st = state.translational(self.plan.origin_enu_m)
        off = math.dist(st.pos_enu_m, self.plan.initial_enu_m)
        return Phase.SCENARIO, (
            f"flight started: scenario for {self.s.duration_s:g} s, from {1e3 * off:.1f} mm off the "
            f"initial position at {1e3 * math.hypot(*st.vel_enu_m_s):.1f} mm/s"
        )

    def step(self, state: VehicleState, phase: Phase, now: float, age_s: float | None = None) -> FlightStep:
        """The cycle for this state, flown in `phase` (TRANSFER, SETTLE or SCENARIO); age_s: the
        state's age on the vehicle's clock (TIMESYNC), s, when known."""
        assert self.t0_s is not None, "start() first"
        tf = state.t_vehicle_s - self.t0_s
        st = state.translational(self.plan.origin_enu_m)
        phase, notes = self._next_phase(phase, tf, st)
        ref, params, reference_at = self._reference(phase, tf)
        tf_now = None if age_s is None else tf + age_s
        ahead = Lookahead(tf, reference_at, phase is not Phase.TRANSFER, tf_now)
        finished = phase is Phase.SCENARIO and tf - (self.scenario_t0_s or 0.0) >= self.s.duration_s - END_TOLERANCE_S
        dt = self._dt(state.t_vehicle_s)
        if self.cfg.latency is not None and self.cfg.latency.aware:  # the aware law commands every cycle
            dt = self._dt_now(tf if tf_now is None else tf_now)
        try:
            produced = self.producer.produce(st, ref, params, self.adaptive, dt, self.plan, ahead)
        except OutOfBoundsError as exc:
            # keep the state that ended the flight in the record: it is the bound violation
            fault = FaultFound(Fault.OUT_OF_BOUNDS, f"state outside the bounds' domain: {exc}")
            fields = self.producer.estimates(self.adaptive)
            return FlightStep(phase, notes, None, self._record(state, tf, st, ref, phase, now, fields), fault=fault)
        except (
            NonFiniteCommandError,
            InvalidSetpointError,
            InvalidPositionTargetError,
            ValueError,
            ArithmeticError,
        ) as exc:
            fault = FaultFound(Fault.NON_FINITE, f"{type(exc).__name__}: {exc}")
            return FlightStep(phase, notes, None, None, fault=fault)
        self.adaptive = produced.adaptive
        fields = produced.fields if age_s is None else {**produced.fields, "age_s": age_s}
        return FlightStep(
            phase, notes, produced.setpoint, self._record(state, tf, st, ref, phase, now, fields), finished
        )

    def status(self, record: CycleRecord) -> dict[str, Any]:
        """The display's status line."""
        ts = record.t_flight_s - self.scenario_t0_s if self.scenario_t0_s is not None else None
        return {
            "phase": record.phase.value,
            "flight_s": record.t_flight_s,
            "scenario_s": ts,
            "duration_s": self.s.duration_s,
            "error_m": math.dist(record.pos_enu_m, record.pos_ref_enu_m),
            "thrust_norm": record.thrust_norm,
            "age_s": max(record.age_position_s, record.age_attitude_s),
        }

    def _next_phase(self, phase: Phase, tf: float, st: TranslationalState) -> tuple[Phase, tuple[str, ...]]:
        transfer = self.plan.transfer
        if phase is Phase.SCENARIO or transfer is None:
            return phase, ()
        notes: list[str] = []
        if phase is Phase.TRANSFER and tf >= transfer.duration_s:
            phase = Phase.SETTLE
            self._settle_t0_s = tf
            notes.append("transfer done, settling")
        if phase is Phase.SETTLE:
            err = math.dist(st.pos_enu_m, transfer.reference.sample(tf).pos_enu_m)
            if err < self.s.settle_tolerance_m and math.hypot(*st.vel_enu_m_s) < SETTLE_SPEED_M_S:
                self._settled_since_s = self._settled_since_s if self._settled_since_s is not None else tf
            else:
                self._settled_since_s = None
            timed_out = tf - self._settle_t0_s > self.s.settle_timeout_s
            settled = self._settled_since_s is not None and tf - self._settled_since_s >= SETTLE_HOLD_S
            if settled or timed_out:
                if timed_out:
                    notes.append(
                        f"not settled within {self.s.settle_timeout_s:g} s (error {err:.3f} m); "
                        "starting the scenario anyway"
                    )
                phase = Phase.SCENARIO
                self.scenario_t0_s = tf
                notes.append(f"scenario started for {self.s.duration_s:g} s")
        return phase, tuple(notes)

    def _reference(self, phase: Phase, tf: float) -> tuple[ReferenceSample, OuterParams, ReferenceAt]:
        """The phase's reference at flight time tf, its law's parameters, and the reference as a
        function of flight time."""
        transfer = self.plan.transfer
        if phase is Phase.SCENARIO or transfer is None:
            t0, reference, params = self.scenario_t0_s or 0.0, self.plan.reference, self.plan.params
            params = with_corridor(params, self.cfg.corridor, tf - t0)  # a moving corridor's bounds now
        else:
            t0, reference, params = 0.0, transfer.reference, transfer.params

        reference_at = PhaseReference(reference, t0, self.plan.yaw_offset_rad)
        return self._sample(reference_at, tf), params, reference_at

    def _dt_now(self, t_now_s: float) -> float:
        """Flight time since the last cycle (the latency-aware law's adaptive laws integrate the
        time between its commands; the nominal period for the first)."""
        prev, self._last_now_s = self._last_now_s, t_now_s
        return self._since(prev, t_now_s)

    def _dt(self, t_s: float) -> float:
        """Vehicle time since the state last used (the nominal period for the first)."""
        prev, self.last_t_s = self.last_t_s, t_s
        return self._since(prev, t_s)

    def _since(self, prev_s: float | None, t_s: float) -> float:
        """t_s - prev_s (s) within [0, telemetry_max_age_s]; the nominal period without a prev_s."""
        if prev_s is None:
            return self.nominal_dt_s
        return min(max(t_s - prev_s, 0.0), self.s.telemetry_max_age_s)

    def _record(
        self,
        state: VehicleState,
        tf: float,
        st: TranslationalState,
        ref: ReferenceSample,
        phase: Phase,
        now: float,
        fields: dict[str, Any],
    ) -> Callable[[float], CycleRecord]:
        """What makes the cycle's record with the producer's fields and its compute time
        (without a command, after a bound violation, or the baseline's: the command columns stay
        NaN)."""
        return lambda compute_s: self._make_record(state, tf, st, ref, phase, now, fields, compute_s)

    def _make_record(
        self,
        state: VehicleState,
        tf: float,
        st: TranslationalState,
        ref: ReferenceSample,
        phase: Phase,
        now: float,
        fields: dict[str, Any],
        compute_s: float,
    ) -> CycleRecord:
        roll, pitch, yaw = frames.euler_zyx_from_matrix(state.R_enu_from_flu)
        age_pos, age_att = state.ages_s(now)
        return CycleRecord(
            pos_enu_m=st.pos_enu_m,
            vel_enu_m_s=st.vel_enu_m_s,
            pos_ref_enu_m=ref.pos_enu_m,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_enu_rad=yaw,
            yaw_ref_enu_rad=ref.yaw_enu_rad,
            phase=phase,
            t_flight_s=tf,
            t_vehicle_s=state.t_vehicle_s,
            age_position_s=age_pos,
            age_attitude_s=age_att,
            truth_enu_m=self._truth_of(state),
            compute_s=compute_s,
            **fields,
        )

    def _truth_of(self, state: VehicleState) -> Vec3:
        """The ground truth when the state was received, in the record's frame (NaN without one)."""
        p = None if self.truth is None else self.truth.enu_at(state.position.rx_s)
        if p is None:
            return NAN3
        o = self.plan.origin_enu_m
        return (p[0] - o[0], p[1] - o[1], p[2] - o[2])
