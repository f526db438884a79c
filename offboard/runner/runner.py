"""The runner: one flight, its phases in order (see the package's docstring)."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from offboard.config.types import Config
from offboard.control.outer_loop import outer_step
from offboard.link.connection import LinkError
from offboard.link.link import Link
from offboard.link.telemetry import VehicleState
from offboard.runner.baseline import PositionBaseline
from offboard.runner.cycle import CycleRecord
from offboard.runner.engage import Answer, Engage
from offboard.runner.fence import install_fence
from offboard.runner.flight import FlightControl, SetpointProducer, StepFn
from offboard.runner.handover import Handover, failsafe_abort
from offboard.runner.journal import Display, Journal, SignalWatch
from offboard.runner.monitor import FaultFound, Monitor, Tick
from offboard.runner.outcome import EXIT_CODE_SIGTERM, EXIT_CODES, Abort, Fault, FaultReport, FlightResult, Outcome
from offboard.runner.pacing import make_pacer
from offboard.runner.params import ChangedParams
from offboard.runner.phases import FLYING, Phase
from offboard.runner.plan import EngageStep, FlightPlan, make_plan
from offboard.runner.readiness import Anchoring, at_start_now, wait_ready
from offboard.runner.recording import Recording, RecordSink
from offboard.runner.settings import Baseline, Law, Pacing, RunnerSettings
from offboard.runner.setup import Setup, VehicleSetup
from offboard.runner.stream import SetpointStream, Timing
from offboard.runner.takeoff import AutopilotTakeoff

AGE_TOLERANCE_S = 0.002  # a TIMESYNC age this far below the receive-side one is a contradiction


def ready_law(s: RunnerSettings, j: Journal) -> RunnerSettings:
    """--law compiled: compile the outer law, or load it from numba's on-disk cache (a line
    while it compiles, one with the time it took); where numba is not importable, one line and
    the readable Python law (the settings returned say which). The law flown goes to
    summary.json's info."""
    if s.baseline is Baseline.POSITION:
        # no outer law flies: the reference the position targets carry is sampled in Python (a
        # compiled sampler would load numba's cache in the first cycle, 0.2-0.7 s: stale in lockstep)
        s = replace(s, law=Law.PYTHON)
    if s.law is Law.COMPILED:
        from offboard.kernel import law

        ok, why = law.available()
        if not ok:
            j.log("setup", f"{why}: flying the readable Python law (--law python)")
            s = replace(s, law=Law.PYTHON)
        else:
            t0 = time.perf_counter()
            compiled_s = law.warm_up(_JournalLine(j))
            took = time.perf_counter() - t0
            j.info["law_ready_s"] = took
            if compiled_s is None and took > 0.2:
                j.log("setup", f"compiled outer law loaded from numba's cache in {took:.1f} s")
    j.info["law"] = s.law.value
    return s


class _JournalLine:
    """A text stream whose lines go to the journal's setup log (offboard.kernel.law.warm_up's)."""

    def __init__(self, journal: Journal):
        self.journal, self.text = journal, ""

    def write(self, text: str) -> None:
        self.text += text
        if self.text.endswith("..."):
            self.journal.log("setup", self.text)
        if self.text.endswith("\n"):
            self.journal.log("setup", self.text.strip())
            self.text = ""

    def flush(self) -> None:
        pass


@dataclass(frozen=True)
class _Flight:
    """The phases of one flight, once set-up has identified the vehicle and the plan is made."""

    vehicle: VehicleSetup
    plan: FlightPlan
    engage: Engage
    monitor: Monitor
    control: FlightControl
    handover: Handover
    stream: SetpointStream
    anchoring: Anchoring
    takeoff: AutopilotTakeoff  # waiting for the autopilot's own take-off (a TAKEOFF engage step)

    @property
    def ours_on_ground(self) -> bool:
        """We armed it, on the ground: ours to disarm when the flight never happens."""
        return self.engage.armed_by_us and self.plan.landed_start


# who produces the setpoints in place of the default (our outer law): called once the vehicle is
# set up, with the vehicle, the outer law, the scenario's clock (FlightControl.scenario_time_s)
# and a progress log (an event line)
ProducerFactory = Callable[[VehicleSetup, StepFn, Callable[[], float | None], Callable[[str], None]], SetpointProducer]


class Runner:
    """One flight. `run()` returns a FlightResult; it never raises for an expected failure.

    step_fn: the outer law (default `outer_step`), injectable so that tests can make it fail.
    display: optional progress (offboard.records.flight_log.FlightDisplay: events and a status line).
    producer_factory: another setpoint producer for the flight (the excitation of `offboard
    identify --connect`, offboard.runner.excitation); the phases and failsafes stay the same.
    records: where each cycle's record is written at once (offboard.runner.recording; FlightCsv).
    """

    def __init__(
        self,
        cfg: Config,
        settings: RunnerSettings,
        link: Link,
        *,
        step_fn: StepFn = outer_step,
        display: Display | None = None,
        clock: Callable[[], float] = time.monotonic,
        handle_signals: bool = True,
        producer_factory: ProducerFactory | None = None,
        records: RecordSink | None = None,
        peer_fault: Callable[[], str | None] | None = None,
    ):
        self.cfg, self.producer_factory, self.peer_fault = cfg, producer_factory, peer_fault  # peer_fault: see Monitor
        self.s = settings
        self.link = link
        self.step_fn = step_fn
        self.handle_signals = handle_signals
        self.journal = Journal(clock, display)
        self.recording = Recording(records, self.journal, link.connection)
        link.connection.on_note = lambda text: self.journal.log("link", text)
        self.signals = SignalWatch(urgent=lambda: self._phase is Phase.HANDOVER)
        self.changed_params = ChangedParams(link, self.journal)
        self.timing = Timing()
        self.rows: list[CycleRecord] = self.recording.rows  # one per cycle flown, written as they come
        self.fault: FaultReport | None = None
        self._phase = Phase.SETUP
        self._flight: _Flight | None = None
        self._prestream_t0_s: float | None = None

    @property
    def phase(self) -> Phase:
        return self._phase

    def run(self) -> FlightResult:
        if self.handle_signals:
            self.signals.install()
        try:
            try:
                outcome, reason = self._fly()
            except Abort as a:
                outcome, reason = a.outcome, a.reason
                self.journal.note("abort", reason)  # the CLI prints it
                if self._flight is not None:
                    self._flight.handover.after_abort(self.fault is not None, self._flight.ours_on_ground)
                self.changed_params.restore()
            except KeyboardInterrupt:  # a second signal while handing over
                outcome, reason = Outcome.INTERRUPTED, "interrupted"
            except LinkError as exc:  # the socket itself failed outside the flight loop
                engaged = self._phase in FLYING or self._phase is Phase.HANDOVER
                outcome, reason = (Outcome.FAILSAFE if engaged else Outcome.NO_CONNECTION), str(exc)
                self.journal.note("abort", reason)
            except Exception as exc:  # a bug outside the flight loop (that one's is a failsafe)
                outcome, reason = Outcome.INTERNAL_ERROR, _internal_error(self, exc)
            self.recording.close()
            self._enter(Phase.DONE)
            return _result(self, outcome, reason)
        finally:
            self.signals.restore()

    def _fly(self) -> tuple[Outcome, str]:
        """The flight in its order; raises Abort when it cannot go on."""
        self.s = ready_law(self.s, self.journal)  # first: the compile (or cache load) is no cycle's, nor the link's
        if self.s.pacing is Pacing.REALTIME:
            self.link.sync_clock()  # each state's true age: offboard.link.timesync
        vehicle = Setup(self.cfg, self.s, self.link, self.journal, self.changed_params, lambda: self.signals.name).run()
        vehicle = self._ready(vehicle)  # the vehicle can arm: its estimate has converged
        f = self._flight = self._prepare(vehicle)  # the plan
        found, now = self._stream(f)  # pre-stream, engage, fly
        if found is not None:
            self._failsafe(f, found, now)  # raises Abort
        self._enter(Phase.HANDOVER)
        return f.handover.end_of_flight()

    def _enter(self, phase: Phase) -> None:
        """The one place the phase changes."""
        if phase in (Phase.HANDOVER, Phase.DONE) and "phase_at_end" not in self.journal.info:
            self.journal.info["phase_at_end"] = self._phase.value  # the phase the flight ended in
        self._phase = phase

    def _ready(self, vehicle: VehicleSetup) -> VehicleSetup:
        """Wait until the vehicle can arm; the state at start is then taken again."""
        self._enter(Phase.READY)
        wait_ready(self.link, vehicle.autopilot, self.s, self.journal, lambda: self.signals.name)
        return replace(vehicle, at_start=at_start_now(self.link, vehicle.at_start))

    def _prepare(self, vehicle: VehicleSetup) -> _Flight:
        vehicle, producer = self._producer(vehicle)
        cfg, s, ap, j = self.cfg, self.s, vehicle.autopilot, self.journal
        plan = make_plan(cfg, s, ap, vehicle.at_start)
        j.info.update(
            origin_local_enu_m=list(plan.origin_enu_m),
            landed_start=plan.landed_start,
            transfer=plan.transfer is not None,
            start_scenario_enu_m=list(plan.start_scenario_enu_m),
        )
        j.log(
            "plan",
            f"scenario origin {plan.origin_note}; start {plan.start_error_m:.2f} m from the initial position"
            + (", taking off / transferring first" if plan.transfer is not None else ""),
        )
        if plan.refusal is not None:
            raise Abort(Outcome.REFUSED, plan.refusal)
        install_fence(cfg, self.link, ap, j, self.changed_params, plan)  # before arming: the vehicle's own fence
        return _Flight(
            vehicle,
            plan,
            Engage(self.link, ap, plan.engage_steps, j, plan.takeoff_alt_m),
            Monitor(ap, s.telemetry_max_age_s, vehicle.heartbeat_timeout_s, self.peer_fault),
            FlightControl(
                cfg,
                s,
                plan,
                vehicle.thrust_model,
                vehicle.thrust_range,
                self.step_fn,
                j,
                self.link.telemetry.truth,
                producer,
            ),
            Handover(self.link, ap, s, j, lambda: self.signals.received is not None, self.changed_params),
            SetpointStream(self.link, self.timing),
            Anchoring(cfg, s, ap, vehicle.at_start, self.link),
            AutopilotTakeoff(self.link, ap.name, plan.takeoff_alt_m, j),
        )

    def _producer(self, vehicle: VehicleSetup) -> tuple[VehicleSetup, SetpointProducer | None]:
        """Who produces the setpoints: our outer law (None: the default), or with --baseline position
        the autopilot's own position controller, under its position_baseline() profile; or the factory's."""
        if self.producer_factory is not None and self.s.baseline is not Baseline.POSITION:
            log = lambda text: self.journal.log("excite", text)  # noqa: E731
            return vehicle, self.producer_factory(vehicle, self.step_fn, self._scenario_time_s, log)
        if self.s.baseline is not Baseline.POSITION:
            return vehicle, None
        ap = vehicle.autopilot.position_baseline()
        self.journal.info["baseline"] = self.s.baseline.value
        self.journal.log(
            "plan",
            f"baseline: the reference goes to {ap.name}'s own position controller as "
            f"SET_POSITION_TARGET_LOCAL_NED in {ap.offboard_name}",
        )
        return replace(vehicle, autopilot=ap), PositionBaseline()

    def _scenario_time_s(self) -> float | None:
        return self._flight.control.scenario_time_s if self._flight is not None else None

    def _stream(self, f: _Flight) -> tuple[FaultFound | None, float]:
        """Stream until the flight is over (None) or a fault is found; and the cycle's time."""
        ap, v = f.vehicle.autopilot, f.vehicle.at_start
        if not f.plan.prestream:
            self.journal.log(
                "prestream",
                f"{ap.name} applies setpoints in {ap.mode_name(v.custom_mode)}: no pre-stream, "
                "engaging with the controller's first setpoint",
            )
            self._enter(Phase.ENGAGE)
        else:
            names = {EngageStep.ARM: "arming", EngageStep.TAKEOFF: "take-off"}
            steps = " and ".join(names.get(x, ap.offboard_name) for x in f.plan.engage_steps)
            self._enter(Phase.PRESTREAM)
            self.journal.log("prestream", f"streaming hold setpoints for {self.s.prestream_s:g} s before {steps}")
        pacer = make_pacer(
            self.s, self.link, self.journal.clock, self.timing, lambda: self.signals.received is not None
        )
        while True:
            try:
                tick = pacer.wait()
                found = f.monitor.check(tick, f.engage.confirmed_s, self.signals.name)
                if found is None and tick.state is not None:
                    found, done = self._cycle(f, tick, tick.state)
                    if done:
                        return None, tick.now_s
            except (Abort, LinkError):
                raise
            except Exception as exc:  # our own fault (the law, a record writer, a bug): the safe action
                return FaultFound(Fault.INTERNAL_ERROR, one_line(exc)), self.journal.clock()
            if found is not None:
                return found, tick.now_s

    def _cycle(self, f: _Flight, tick: Tick, state: VehicleState) -> tuple[FaultFound | None, bool]:
        """One control period: (a fault, whether the flight is over)."""
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        now = tick.now_s
        found = self._anchor(f, state)
        if found is not None:
            return found, False
        if self._phase is Phase.PRESTREAM:
            f.stream.send(f.control.safe_setpoint(state), now, flying=False)
            if self._prestream_t0_s is None:
                self._prestream_t0_s = state.t_vehicle_s
            streamed_s = state.t_vehicle_s - self._prestream_t0_s
            if streamed_s >= self.s.prestream_s:
                self._enter(Phase.ENGAGE)
                self.journal.log("engage", f"pre-stream done ({streamed_s:.2f} s)")
            return None, False
        if self._phase is Phase.ENGAGE:
            if not f.engage.step(now):
                f.stream.send(f.control.safe_setpoint(state), now, flying=False)
                return None, False
            self._anchor(f, state)  # the ARM may just have been confirmed (a reset is seen next cycle)
            if f.plan.engage_steps[-1] is EngageStep.TAKEOFF:
                # the autopilot's own take-off first: nothing sent meanwhile (takeoff.py: any position
                # target would switch ArduPilot's GUIDED out of its take-off and keep it on the ground)
                self._enter(Phase.TAKEOFF)
                f.stream.pause()
                f.takeoff.begin(now)
                return None, False
            self._start_flight(f, state)  # the last step was just sent: this cycle's setpoint is the flight's
        answer = f.engage.check(now)
        if answer is Answer.RETRY:  # the vehicle never flew it: call the flight off until resent
            self._enter(Phase.ENGAGE)
            self.recording.clear()
            f.stream.send(f.control.safe_setpoint(state), now, flying=False)
            return None, False
        if answer is Answer.CONFIRMED:
            self.journal.info["engaged_attempts"] = f.engage.attempts
            if f.engage.attempts > 1 and self._phase is not Phase.TAKEOFF:
                # an earlier attempt may have been lost: restart the flight clock at confirmation
                self.journal.log("engage", f"confirmed on attempt {f.engage.attempts}: restarting the flight clock")
                self._start_flight(f, state)
        if self._phase is Phase.TAKEOFF:
            height_m = _height_above_takeoff_m(f.control.plan, self.s, state)
            up, found = f.takeoff.up(now, height_m, state, f.engage.confirmed_s is not None)
            if not up:
                return found, False
            f.control.from_where_it_is(state)  # the transfer from up there; the take-off point stays the origin
            self._start_flight(f, state)
        return self._control(f, tick, state, (t_start, cpu_start))

    def _anchor(self, f: _Flight, state: VehicleState) -> FaultFound | None:
        """The take-off point re-taken at arming or after a reset on the ground; a reset in flight."""
        plan, found = f.anchoring.check(self._phase, state, f.engage.arm_confirmed, self.journal, f.control.plan)
        if plan is not None:
            f.control.plan = plan
        return found

    def _start_flight(self, f: _Flight, state: VehicleState) -> None:
        phase, text = f.control.start(state)
        self.recording.clear()
        self._enter(phase)
        self.journal.log("fly", text)

    def _control(
        self, f: _Flight, tick: Tick, state: VehicleState, started: tuple[float, float]
    ) -> tuple[FaultFound | None, bool]:
        """A flying cycle: the control law, the setpoint sent, the record and the timing."""
        found = Monitor.vehicle_clock(f.control.last_t_s, state.t_vehicle_s)
        if found is not None:
            return found, False
        age_s, found = _age_or_fault(self, state, tick.now_s)
        if found is not None:
            return found, False
        step = f.control.step(state, self._phase, tick.now_s, age_s)
        if step.phase is not self._phase:
            self._enter(step.phase)
        for note in step.notes:
            self.journal.log("fly", note)
        if step.make_record is None or step.setpoint is None or step.fault is not None:
            if (ended := step.record) is not None:
                self.recording.keep(f.control.scenario_t0_s, ended)  # the state that ended the flight
            return step.fault, False
        if step.finished:
            self.recording.keep(f.control.scenario_t0_s, step.make_record(0.0))
            return None, True
        sent = f.stream.send(step.setpoint, tick.now_s, flying=True)
        compute_s = sent.encoded_s - started[0]
        self.timing.compute_s.append(compute_s)
        self.timing.compute_cpu_s.append(sent.encoded_cpu_s - started[1])
        self.timing.send_s.append(sent.sent_s - sent.encoded_s)
        self.timing.telemetry_age_s.append(max(state.ages_s(tick.now_s)))
        self.recording.keep(f.control.scenario_t0_s, record := step.make_record(compute_s))  # after the send
        if self.journal.display is not None:
            self.journal.status(f.control.status(record))
        return None, False

    def _failsafe(self, f: _Flight, found: FaultFound, now: float) -> None:
        """Streaming has stopped (the loop is left): the failsafe action, then Abort."""
        engaged = self._phase in FLYING
        state, plan = self.link.telemetry.snapshot(), f.control.plan
        height_above_takeoff_m = None
        if state is not None and plan.landed_start:
            height_above_takeoff_m = _height_above_takeoff_m(plan, self.s, state)
        self.fault, sent = f.handover.act_on_fault(
            found, self._phase, now, engaged, f.ours_on_ground, height_above_takeoff_m
        )
        if engaged:
            self._enter(Phase.HANDOVER)
            f.handover.confirm_failsafe(self.fault, sent)
        raise failsafe_abort(self.fault, engaged)


def _age_or_fault(runner: Runner, state: VehicleState, now_s: float) -> tuple[float, FaultFound | None]:
    """The state's age (sample_age; into the loop's timing), and the stale-telemetry fault when it
    is older than [latency] worst_age_s."""
    age_s, source = sample_age(runner.s.pacing, runner.link, state, now_s)
    runner.timing.sample_age_s.append(age_s)
    runner.timing.age_sources[source] += 1
    lat = runner.cfg.latency
    return age_s, None if lat is None else Monitor.sample_age(age_s, source, lat.worst_age_s)


def sample_age(pacing: Pacing, link: Link, state: VehicleState, now_s: float) -> tuple[float, str]:
    """(the state's age on the vehicle's clock, s; where it came from): "timesync" (the vehicle's
    clock now, offboard.link.timesync, minus the state's timestamp: the link's latency included),
    "receive" (how long ago it arrived: no TIMESYNC answer yet, or an answer that contradicts it),
    "lockstep" (0: the vehicle waits for our setpoint)."""
    if pacing is Pacing.LOCKSTEP:
        return 0.0, "lockstep"
    received = max(0.0, now_s - state.position.rx_s)
    sync = link.clock_sync
    vehicle_now = sync.vehicle_time_s(now_s)
    if vehicle_now is None:
        return received, "receive"
    age = vehicle_now - state.t_vehicle_s
    # a sample cannot be younger than the time since it arrived (beyond the offset's own error)
    if age < received - (sync.uncertainty_s or 0.0) - AGE_TOLERANCE_S:
        return received, "receive"
    return max(age, 0.0), "timesync"


def _result(runner: Runner, outcome: Outcome, reason: str) -> FlightResult:
    """The flight's result from what the runner kept."""
    code = EXIT_CODES[outcome]
    if outcome is Outcome.INTERRUPTED and runner.signals.received == signal.SIGTERM:
        code = EXIT_CODE_SIGTERM
    j = runner.journal
    return FlightResult(
        outcome,
        reason,
        code,
        j.info.get("autopilot"),
        j.events,
        runner.fault,
        runner.rows,
        runner._flight.control.scenario_t0_s if runner._flight is not None else None,
        runner.timing.summary(1.0 / runner.s.rate_hz),
        j.info | {"link_counters": _link_counters(runner.link), "clock_sync": runner.link.clock_sync.summary()},
        j.clock() - j.t0_s,
        j.t0_s,
    )


def _height_above_takeoff_m(plan: FlightPlan, s: RunnerSettings, state: VehicleState) -> float:
    """The estimate's height above the take-off point (the origin is it raised by origin_altitude_m)."""
    return state.pos_enu_m[2] - (plan.origin_enu_m[2] - s.origin_altitude_m)


def _link_counters(link: Link) -> dict:
    """What the link dropped, for the summary: frames it could not trust and samples it refused."""
    tel = link.telemetry
    return {
        **vars(link.connection.counters),
        "telemetry_invalid_dropped": tel.rejected,
        "telemetry_older_dropped": tel.stale,
    }


def _internal_error(runner: Runner, exc: Exception) -> str:
    """An exception escaped a phase outside the flight loop (set-up, hand-over, a failsafe's own
    confirmation): the safe action, best effort, when none was taken yet and the vehicle is ours
    (engaging, flying, or handed over but not yet shown holding or landing); the reason, one line."""
    reason = f"internal error: {one_line(exc)}"
    runner.journal.note("abort", reason)
    f, phase = runner._flight, runner.phase
    if f is None or runner.fault is not None or phase not in (*FLYING, Phase.ENGAGE, Phase.HANDOVER):
        return reason
    ap, hb = f.vehicle.autopilot, runner.link.connection.vehicle
    if (
        phase is Phase.HANDOVER
        and hb is not None
        and any(ap.same_mode(hb.custom_mode, m) for m in (ap.hold_mode, ap.land_mode))
    ):
        return reason  # the end of the flight's hold or land is already flying
    engaged = phase is not Phase.ENGAGE
    try:
        found = FaultFound(Fault.INTERNAL_ERROR, one_line(exc))
        runner.fault, sent = f.handover.act_on_fault(found, phase, runner.journal.clock(), engaged, f.ours_on_ground)
        if engaged:
            f.handover.confirm_failsafe(runner.fault, sent)
    except Exception as again:  # the safe action itself failed: nothing more we can command
        runner.journal.note("abort", f"the safe action failed too: {one_line(again)}")
    return reason


def one_line(exc: BaseException) -> str:
    """An exception as one line for the user: its type and its first line."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
