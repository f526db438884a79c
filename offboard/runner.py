"""The offboard runner: the paper's outer loop flying a PX4 or ArduPilot vehicle over MAVLink.

Sequence (each step confirmed from the vehicle's own reports):

 1. wait for the autopilot's HEARTBEAT and identify it (`link.autopilot`)
 2. request the telemetry it needs at the control rate (ODOMETRY, or LOCAL_POSITION_NED +
    ATTITUDE_QUATERNION), EXTENDED_SYS_STATE and HOME_POSITION; read the hover thrust
    (MPC_THR_HOVER / MOT_THST_HOVER); ArduPilot: set GUID_OPTIONS bit 3 and check the echo
 3. wait for a valid local position
 4. anchor the scenario: bounds and references are relative to the take-off point (a landed
    vehicle's position; PX4's local z on the ground is not 0), raised by runner.origin_altitude_m;
    a vehicle already flying is taken to be at the scenario's initial position
 5. stream setpoints (current attitude, safe thrust) for >= runner.prestream_s, then engage in
    the autopilot's order (PX4: arm, OFFBOARD; ArduPilot: GUIDED_NOGPS, arm). The setpoint sent
    with the last engage command is already the controller's: the flight clock starts there, so
    that the first setpoint the vehicle applies is the flight's first
 6. fly: a landed vehicle first takes off and is blended (quintic) to the initial position inside
    bounds that also contain the take-off point, settles, then the scenario runs for its duration
 7. hand over: runner.end_action (hold or land, then wait for landed and disarmed)

Failsafes, checked every cycle once setpoints stream; each is logged with the time it was
detected and the time the action was taken (< 0.5 s apart by construction: the action is taken
in the cycle that detects the fault):

    fault                                   action
    stale telemetry (> telemetry_max_age_s) stop streaming + runner.failsafe_action
    lost heartbeat / link closed            stop streaming (the autopilot's own offboard-loss
                                            failsafe acts) + the failsafe action, best effort
                                            (heartbeats are requested at 10 Hz; where the vehicle
                                            agrees the timeout is at most 0.5 s)
    vehicle left OFFBOARD / disarmed        stop streaming (someone else has the vehicle)
    state outside the bounds' domain        stop streaming + failsafe action
    non-finite command / invalid setpoint   never sent; stop streaming + failsafe action
    Ctrl-C / SIGTERM                        stop streaming + failsafe action, exit 130 / 143

Hand-over always stops the stream first: ArduPilot applies SET_ATTITUDE_TARGET in GUIDED too, so
streaming on would take the vehicle back from its hold.

Pacing: real time at a fixed rate (monotonic clock deadlines), or lockstep with a simulated
vehicle that advances one period per setpoint: then the runner is telemetry driven (wait for the
fresh state, compute, send). In both the flight clock is the vehicle's timestamp of the state used.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard import frames
from offboard.config import Config, ConfigError
from offboard.control.barrier import OutOfBoundsError, PositionBounds
from offboard.control.linalg import Vec3
from offboard.control.outer_loop import Method, NonFiniteCommandError, outer_step
from offboard.control.position import PositionAdaptiveState
from offboard.link.autopilot import GUID_OPTIONS_THRUST_AS_THRUST, AutopilotKind, IdentifyError, identify
from offboard.link.commands import Command, CommandResult
from offboard.link.connection import LinkError
from offboard.link.link import Link
from offboard.link.setpoint import (
    AttitudeSetpoint,
    InvalidSetpointError,
    encode,
    hold_setpoint,
    level_attitude_enu,
    setpoint_from_command,
    thrust_range,
)
from offboard.link.telemetry import Source, VehicleState
from offboard.thrust_model import ThrustModel
from offboard.trajectory import Blend, Hover

MIN_RATE_HZ, MAX_RATE_HZ = 50.0, 250.0
MODE_GRACE_S = 0.3  # heartbeats this soon after the confirming ACK may predate the switch
SETTLE_SPEED_M_S = 0.1
SETTLE_HOLD_S = 0.5
TRANSFER_MARGIN_M = 0.5
HANDOVER_CONFIRM_S = 3.0
ENGAGE_TEMP_REJECT_RETRIES = 3
HEARTBEAT_RATE_HZ = 10.0
FAST_HEARTBEAT_TIMEOUT_S = 0.5  # the heartbeat timeout when the vehicle sends HEARTBEAT_RATE_HZ
SPIN_S = 0.0003  # real time: sleep on the socket until this close to the deadline, then spin


class Pacing(str, Enum):
    REALTIME = "realtime"
    LOCKSTEP = "lockstep"


class Phase(str, Enum):
    SETUP = "setup"
    PRESTREAM = "prestream"
    ENGAGE = "engage"
    TRANSFER = "transfer"
    SETTLE = "settle"
    SCENARIO = "scenario"
    HANDOVER = "handover"
    DONE = "done"


FLYING = (Phase.TRANSFER, Phase.SETTLE, Phase.SCENARIO)
PHASE_CODE = {Phase.TRANSFER: 0.0, Phase.SETTLE: 1.0, Phase.SCENARIO: 2.0}


class Fault(str, Enum):
    STALE_TELEMETRY = "stale_telemetry"
    LOST_HEARTBEAT = "lost_heartbeat"
    LEFT_OFFBOARD = "left_offboard"
    OUT_OF_BOUNDS = "out_of_bounds"
    NON_FINITE = "non_finite_command"
    INTERRUPTED = "interrupted"


class Outcome(str, Enum):
    COMPLETED = "completed"
    FAILSAFE = "failsafe"
    REFUSED = "refused"  # the vehicle refused to arm, to change mode or a parameter
    NO_CONNECTION = "no_connection"
    INTERRUPTED = "interrupted"


EXIT_CODES = {
    Outcome.COMPLETED: 0,
    Outcome.NO_CONNECTION: 3,
    Outcome.REFUSED: 4,
    Outcome.FAILSAFE: 5,
    Outcome.INTERRUPTED: 130,
}


# ---- settings ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunnerSettings:
    """The config's [runner] table plus the command line's choices (units in the names)."""

    rate_hz: float
    duration_s: float
    pacing: Pacing = Pacing.REALTIME
    autopilot: str = "auto"
    hover_thrust_norm: float = 0.5
    hover_thrust_source: str = "vehicle"
    telemetry_max_age_s: float = 0.2
    heartbeat_timeout_s: float = 2.0
    connect_timeout_s: float = 10.0
    position_timeout_s: float = 90.0
    prestream_s: float = 1.0
    origin_altitude_m: float = 0.0
    airborne_anchor: str = "vehicle"
    transfer_speed_m_s: float = 0.75
    settle_tolerance_m: float = 0.05
    settle_timeout_s: float = 5.0
    blend_s: float = 0.0
    end_action: str = "land"
    failsafe_action: str = "hold"
    land_timeout_s: float = 60.0

    @staticmethod
    def from_config(
        cfg: Config,
        rate_hz: float | None = None,
        duration_s: float | None = None,
        pacing: Pacing = Pacing.REALTIME,
        autopilot: str = "auto",
    ) -> RunnerSettings:
        r = dict(cfg.tables.get("runner", {}))
        rate = float(rate_hz) if rate_hz is not None else cfg.rates.outer_hz
        if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
            raise ConfigError(f"setpoint rate {rate:g} Hz is outside {MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} Hz")
        duration = float(duration_s) if duration_s is not None else cfg.duration_s
        if not (math.isfinite(duration) and duration > 0):
            raise ConfigError(f"duration {duration} s must be positive")
        if r.get("prestream_s", 1.0) < 1.0:
            raise ConfigError(
                f"runner.prestream_s: must be >= 1 s (autopilots want a live stream first), got {r['prestream_s']}"
            )
        if not 0.0 < r.get("hover_thrust_norm", 0.5) < 1.0:
            raise ConfigError("runner.hover_thrust_norm: must be below 1")
        known = {k: r[k] for k in r if k in RunnerSettings.__dataclass_fields__}
        return RunnerSettings(rate_hz=rate, duration_s=duration, pacing=pacing, autopilot=autopilot, **known)


# ---- results ----------------------------------------------------------------------------------


@dataclass
class Event:
    t_s: float  # since the runner started (monotonic)
    kind: str
    text: str


@dataclass
class FaultReport:
    fault: Fault
    detail: str
    phase: str
    detected_s: float  # monotonic, relative to the runner's start
    action: str
    action_s: float
    last_good_s: float | None = None  # when the thing that went missing was last seen
    confirmed: bool | None = None  # the vehicle confirmed the failsafe mode

    @property
    def latency_s(self) -> float:
        return self.action_s - self.detected_s


@dataclass
class Timing:
    periods_s: list = field(default_factory=list)
    compute_s: list = field(default_factory=list)  # state in -> setpoint message encoded (wall)
    compute_cpu_s: list = field(default_factory=list)  # the same in this thread's CPU time
    send_s: list = field(default_factory=list)  # the send itself (socket syscall, tlog write)
    telemetry_age_s: list = field(default_factory=list)
    overruns: int = 0

    def summary(self, nominal_period_s: float) -> dict:
        import numpy as np

        def stats(xs, scale=1.0):
            if not xs:
                return None
            a = np.asarray(xs) * scale
            return {"mean": float(a.mean()), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

        jitter = [abs(p - nominal_period_s) for p in self.periods_s]
        per = stats(self.periods_s)
        return {
            "cycles": len(self.compute_s),
            "period_nominal_s": nominal_period_s,
            "period_mean_s": per["mean"] if per else None,
            "period_jitter_p99_s": stats(jitter)["p99"] if jitter else None,
            "period_jitter_max_s": stats(jitter)["max"] if jitter else None,
            "compute_s": stats(self.compute_s),
            "compute_cpu_s": stats(self.compute_cpu_s),
            "send_s": stats(self.send_s),
            "telemetry_age_s": stats(self.telemetry_age_s),
            "overruns": self.overruns,
        }


@dataclass
class FlightResult:
    outcome: Outcome
    reason: str
    exit_code: int
    autopilot: str | None = None
    events: list = field(default_factory=list)
    fault: FaultReport | None = None
    rows: list = field(default_factory=list)  # raw per-cycle rows (see flight_log.FLIGHT_COLUMNS)
    scenario_t0_flight_s: float | None = None
    timing: dict | None = None
    info: dict = field(default_factory=dict)
    wall_time_s: float = 0.0


class _Abort(Exception):
    def __init__(self, outcome: Outcome, reason: str):
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason


class _FaultRaised(Exception):
    def __init__(self, fault: Fault, detail: str, last_good_s: float | None = None):
        super().__init__(detail)
        self.fault = fault
        self.detail = detail
        self.last_good_s = last_good_s


# ---- the runner -------------------------------------------------------------------------------


class Runner:
    """One flight. `run()` returns a FlightResult; it never raises for an expected failure.

    step_fn: the outer law (default `outer_step`), injectable so that tests can make it fail.
    display: optional object with `event(Event)` and `status(dict)` for progress.
    """

    def __init__(
        self,
        cfg: Config,
        settings: RunnerSettings,
        link: Link,
        *,
        step_fn: Callable = outer_step,
        display=None,
        clock: Callable[[], float] = time.monotonic,
        handle_signals: bool = True,
    ):
        self.cfg = cfg
        self.s = settings
        self.link = link
        self.step_fn = step_fn
        self.display = display
        self.clock = clock
        self.handle_signals = handle_signals
        self.params_scn = cfg.outer_params(Method.ADAPTIVE)
        self.dt_s = 1.0 / settings.rate_hz
        self.heartbeat_timeout_s = settings.heartbeat_timeout_s  # shortened when heartbeats come fast
        self.events: list[Event] = []
        self.rows: list[tuple] = []
        self.timing = Timing()
        self.info: dict = {}
        self._t_start = clock()
        self._signal: int | None = None
        self.phase = Phase.SETUP
        self.autopilot = None
        # anchoring and flight state
        self.origin_enu_m: Vec3 = (0.0, 0.0, 0.0)
        self.landed_start = False
        self.thrust_model: ThrustModel | None = None
        self.adaptive = PositionAdaptiveState()
        self._last_state: VehicleState | None = None
        self._flight_t0: float | None = None  # flight clock at the start (s)
        self._scenario_t0: float | None = None  # flight time at which the scenario starts
        self._phase_t0 = 0.0
        self._engage_steps: list[str] = []
        self._engage_cmd: Command | None = None
        self._engage_step: str | None = None
        self._engage_temp_rejects = 0
        self._engage_retry_at = -math.inf
        self._armed_by_us = False
        self._confirmed_s: float | None = None  # ACK time of the last engage step (monotonic)
        self._streaming = False
        self._last_send_s: float | None = None
        self._settled_since: float | None = None
        self._guid_options_orig: float | None = None
        self._prestream_t0: float | None = None
        self._fault: FaultReport | None = None
        self._anchored_at_vehicle = False
        self._t_encoded = 0.0
        self._prev_tf: float | None = None
        self._c_encoded = 0.0

    # -- helpers ------------------------------------------------------------------------------
    def _rel(self, t_mono: float) -> float:
        return t_mono - self._t_start

    def log(self, kind: str, text: str) -> None:
        ev = Event(self._rel(self.clock()), kind, text)
        self.events.append(ev)
        if self.display is not None:
            self.display.event(ev)

    def _check_signal(self) -> None:
        if self._signal is not None:
            raise _FaultRaised(Fault.INTERRUPTED, f"{signal.Signals(self._signal).name} received")

    @staticmethod
    def _flight_clock(state: VehicleState) -> float:
        """The flight clock is the vehicle's timestamp of the state, in both pacings: the reference
        is sampled at the instant the state was measured (as in the in-process study), so that
        telemetry latency and our own timing jitter do not show up as tracking error."""
        return state.t_vehicle_s

    # -- public -------------------------------------------------------------------------------
    def run(self) -> FlightResult:
        old = {}
        if self.handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    old[sig] = signal.signal(sig, self._on_signal)
                except ValueError:  # not the main thread
                    pass
        try:
            try:
                self._setup()
                self._loop()
                outcome, reason = self._end()
            except _Abort as a:
                outcome, reason = a.outcome, a.reason
                self.events.append(Event(self._rel(self.clock()), "abort", reason))  # the CLI prints it
                self._safe_abort()
            except KeyboardInterrupt:
                outcome, reason = Outcome.INTERRUPTED, "interrupted"
                self._stop_streaming()
            except LinkError as exc:  # the socket itself failed outside the flight loop
                outcome = (
                    Outcome.FAILSAFE if self.phase in FLYING or self.phase is Phase.HANDOVER else Outcome.NO_CONNECTION
                )
                reason = str(exc)
                self.events.append(Event(self._rel(self.clock()), "abort", reason))
            code = EXIT_CODES[outcome]
            if outcome is Outcome.INTERRUPTED and self._signal == signal.SIGTERM:
                code = 143
            self.phase = Phase.DONE
            self.info["phase_at_end"] = self.phase.value
            return FlightResult(
                outcome,
                reason,
                code,
                self.autopilot.name if self.autopilot else None,
                self.events,
                self._fault,
                self.rows,
                self._scenario_t0,
                self.timing.summary(self.dt_s),
                self.info,
                self.clock() - self._t_start,
            )
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)

    def _safe_abort(self) -> None:
        """After an abort outside a failsafe: a vehicle we armed on the ground is disarmed."""
        hb = self.link.connection.vehicle
        if (
            self._fault is None
            and self._armed_by_us
            and self.landed_start
            and hb is not None
            and hb.armed
            and self.link.connection.is_open
            and not self.link.connection.dead
        ):
            self.link.commands.arm(False)
            self.link.poll(0.2)
            self.log("abort", "disarm sent (the vehicle was armed for this flight and never took off)")
        self._restore_params()

    def _on_signal(self, signum, _frame) -> None:
        if self._signal is not None and self.phase is Phase.HANDOVER:
            raise KeyboardInterrupt  # a second Ctrl-C while handing over: stop waiting
        self._signal = signum

    # -- 1..3: set-up (blocking; nothing is streamed yet) --------------------------------------
    def _wait(self, predicate, timeout_s: float) -> bool:
        def pred():
            if self._signal is not None:
                raise _Abort(Outcome.INTERRUPTED, f"{signal.Signals(self._signal).name} received before take-off")
            return predicate()

        return self.link.wait_for(pred, timeout_s)

    def _setup(self) -> None:
        s, link = self.s, self.link
        ep = link.connection.endpoint
        self.log("link", f"connecting to {ep.text or ep} (up to {s.connect_timeout_s:g} s)")
        try:
            link.open(s.connect_timeout_s)
        except LinkError as exc:
            raise _Abort(Outcome.NO_CONNECTION, str(exc)) from None
        self.log("link", f"opened {ep.text or ep}")
        try:
            hb = None
            if self._wait(lambda: link.connection.vehicle is not None, s.connect_timeout_s):
                hb = link.connection.vehicle
        except LinkError as exc:
            raise _Abort(Outcome.NO_CONNECTION, str(exc)) from None
        if hb is None:
            raise _Abort(Outcome.NO_CONNECTION, self._no_heartbeat_reason())
        try:
            ap = identify(hb, s.autopilot)
        except IdentifyError as exc:
            raise _Abort(Outcome.REFUSED, str(exc)) from None
        self.autopilot = link.autopilot = ap
        self.info["autopilot"] = ap.name
        self.log(
            "link",
            f"heartbeat: {ap.name} sysid {hb.sysid} compid {hb.compid}, mode "
            f"{ap.mode_name(hb.custom_mode)}, {'armed' if hb.armed else 'disarmed'}",
        )
        self._request_streams()
        self._read_params()
        self._wait_position()
        self._anchor()

    def _no_heartbeat_reason(self) -> str:
        link, ep = self.link, self.link.connection.endpoint
        text = f"no heartbeat from {ep.text or ep} within {self.s.connect_timeout_s:g} s"
        c = link.connection.counters
        if c.unsigned_rejected:
            text += f" ({c.unsigned_rejected} unsigned messages refused: the vehicle does not sign; drop --signing-key)"
        elif c.bad_data:
            text += f" ({c.bad_data} undecodable packets: wrong --signing-key, or not MAVLink)"
        elif c.received:
            text += f" ({c.received} messages, none a flight controller's heartbeat)"
        elif ep.transport.value == "tcp" and ep.port == 5760:
            text += " (ArduPilot SITL serves one client on 5760: is MAVProxy connected? try 5762)"
        return text

    def _request_streams(self) -> None:
        link, ap, rate = self.link, self.autopilot, self.s.rate_hz
        link.telemetry.set_source(ap.telemetry_source)
        cmds = [link.commands.set_message_interval(m, rate) for m in ap.telemetry_messages()]
        # heartbeats faster than 1 Hz (where the autopilot allows it) so that a mode change by
        # someone else is seen within HEARTBEAT_RATE_HZ's period, not a second
        hb_cmd = link.commands.set_message_interval(mav.MAVLINK_MSG_ID_HEARTBEAT, HEARTBEAT_RATE_HZ)
        extra = [hb_cmd, link.commands.set_message_interval(mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0)]
        if ap.kind is AutopilotKind.ARDUPILOT:
            extra.append(link.commands.set_message_interval(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0))
        extra.append(link.commands.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION))
        self._wait(lambda: all(c.done for c in cmds + extra), 4.0)
        refused = [c for c in cmds if c.refused]
        if refused and ap.telemetry_source == Source.ODOMETRY:
            self.log("link", f"{refused[0].describe()}: falling back to LOCAL_POSITION_NED + ATTITUDE_QUATERNION")
            link.telemetry.set_source(Source.POSITION_AND_ATTITUDE)
            cmds = [
                link.commands.set_message_interval(m, rate)
                for m in (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
            ]
            self._wait(lambda: all(c.done for c in cmds), 4.0)
            refused = [c for c in cmds if c.refused]
        if refused:
            raise _Abort(Outcome.REFUSED, f"vehicle refused the telemetry rate: {refused[0].describe()}")
        for c in cmds:
            if c.timed_out or not c.done:
                self.log(
                    "link", f"{c.describe()} (continuing; the stream may already run){link.connection.signing_hint()}"
                )
        self.info["telemetry_source"] = link.telemetry.source
        self.info["heartbeat_hz"] = HEARTBEAT_RATE_HZ if hb_cmd.accepted else 1.0
        if hb_cmd.accepted:
            self.heartbeat_timeout_s = min(self.s.heartbeat_timeout_s, FAST_HEARTBEAT_TIMEOUT_S)
        else:
            self.log("link", f"{hb_cmd.describe()}: heartbeats stay at 1 Hz, a mode change is seen within 1 s")
        self.info["heartbeat_timeout_s"] = self.heartbeat_timeout_s
        self.log("link", f"requested {link.telemetry.source} at {rate:g} Hz")

    def _param(self, name: str, value=None, param_type=mav.MAV_PARAM_TYPE_REAL32):
        params = self.link.params
        req = params.read(name) if value is None else params.set(name, value, param_type)
        self._wait(lambda: req.done, 3.0)
        return params.settle(req)

    def _read_params(self) -> None:
        s, ap = self.s, self.autopilot
        hover = s.hover_thrust_norm
        source = "config"
        if s.hover_thrust_source == "vehicle":
            req = self._param(ap.hover_thrust_param)
            if req.ok and ap.valid_hover_thrust(req.value):
                hover, source = float(req.value), ap.hover_thrust_param
            elif req.ok:
                self.log("param", f"{ap.hover_thrust_param} = {req.value} is implausible; using the config's {hover}")
            else:
                self.log("param", f"{ap.hover_thrust_param} not reported; using the config's hover thrust {hover}")
        self.thrust_model = ThrustModel(self.cfg.model.mass_kg, self.cfg.model.gravity_m_s2, hover)
        lim = self.cfg.limits
        self.thrust_range = thrust_range(self.thrust_model, lim.thrust_min_n, lim.thrust_max_n)
        self.info["hover_thrust_norm"] = hover
        self.info["hover_thrust_source"] = source
        self.log(
            "param",
            f"hover thrust {hover:.3f} ({source}): {self.thrust_model.newtons_per_unit:.2f} N per "
            f"unit thrust for the nominal {self.cfg.model.mass_kg:g} kg",
        )
        if ap.kind is AutopilotKind.PX4:
            fwd = self._param("MAV_FWDEXTSP")
            if fwd.ok and int(fwd.value) == 0:
                raise _Abort(Outcome.REFUSED, "MAV_FWDEXTSP = 0: PX4 ignores external setpoints (set it to 1)")
            loss = self._param("COM_OF_LOSS_T")
            if loss.ok:
                self.info["COM_OF_LOSS_T"] = loss.value
        else:
            req = self._param("GUID_OPTIONS")
            if not req.ok:
                raise _Abort(Outcome.REFUSED, "ArduPilot did not report GUID_OPTIONS; cannot make thrust mean thrust")
            current = int(req.value)
            self.info["GUID_OPTIONS_before"] = current
            if not current & GUID_OPTIONS_THRUST_AS_THRUST:
                want = current | GUID_OPTIONS_THRUST_AS_THRUST
                set_req = self._param("GUID_OPTIONS", want, req.param_type or mav.MAV_PARAM_TYPE_INT32)
                if not set_req.ok:
                    got = "no echo" if set_req.value is None else f"echo {set_req.value:g}"
                    raise _Abort(Outcome.REFUSED, f"ArduPilot did not confirm GUID_OPTIONS = {want} ({got})")
                self._guid_options_orig = float(current)
                self.log("param", f"GUID_OPTIONS {current} -> {want} (thrust is thrust), confirmed by echo")
            else:
                self.log("param", f"GUID_OPTIONS = {current}: thrust is already thrust")
            timeout = self._param("GUID_TIMEOUT")
            if timeout.ok:
                self.info["GUID_TIMEOUT"] = timeout.value

    def _wait_position(self) -> None:
        link, s = self.link, self.s
        t0 = self.clock()
        next_note = t0 + 5.0
        while True:
            if self._wait(lambda: link.telemetry.snapshot() is not None, 0.5):
                break
            now = self.clock()
            if link.connection.heartbeat_age_s(now) > max(s.heartbeat_timeout_s, 3.0):
                raise _Abort(Outcome.NO_CONNECTION, "vehicle heartbeat lost while waiting for its position")
            if now - t0 > s.position_timeout_s:
                hint = ""
                if link.telemetry.rejected:
                    hint = f" ({link.telemetry.rejected} invalid samples: {link.telemetry.rejected_reason})"
                elif self.autopilot.kind is AutopilotKind.ARDUPILOT:
                    hint = " (ArduPilot publishes LOCAL_POSITION_NED once its EKF has an origin)"
                raise _Abort(Outcome.NO_CONNECTION, f"no valid local position within {s.position_timeout_s:g} s{hint}")
            if now >= next_note:
                next_note = now + 5.0
                gp = (
                    " (GLOBAL_POSITION_INT seen, EKF origin pending)"
                    if link.telemetry.status.global_position_rx_s
                    else ""
                )
                self.log("wait", f"waiting for the vehicle's local position, {now - t0:.0f} s{gp}")
        st = link.telemetry.snapshot()
        self.log(
            "link",
            "position valid: ENU ({:.2f}, {:.2f}, {:.2f}) m, yaw {:.1f} deg".format(
                *st.pos_enu_m, math.degrees(st.yaw_enu_rad)
            ),
        )

    # -- 4: anchoring ---------------------------------------------------------------------------
    def _anchor(self) -> None:
        link, s, cfg = self.link, self.s, self.cfg
        st = link.telemetry.snapshot()
        hb = link.connection.vehicle
        landed_state = link.telemetry.status.landed_state
        self.landed_start = (landed_state == mav.MAV_LANDED_STATE_ON_GROUND) if landed_state else not hb.armed
        init = cfg.initial_position_enu_m
        if self.landed_start:
            p0 = st.pos_enu_m
            self.origin_enu_m = (p0[0], p0[1], p0[2] + s.origin_altitude_m)
            how = f"landed: take-off point ENU ({p0[0]:.2f}, {p0[1]:.2f}, {p0[2]:.2f}) m + {s.origin_altitude_m:g} m"
        elif s.airborne_anchor == "home" and link.telemetry.status.home_enu_m is not None:
            h = link.telemetry.status.home_enu_m
            self.origin_enu_m = (h[0], h[1], h[2] + s.origin_altitude_m)
            how = f"airborne: home ENU ({h[0]:.2f}, {h[1]:.2f}, {h[2]:.2f}) m + {s.origin_altitude_m:g} m"
        else:
            p = st.pos_enu_m
            self.origin_enu_m = (p[0] - init[0], p[1] - init[1], p[2] - init[2])
            how = "airborne: the vehicle is at the scenario's initial position"
            self._anchored_at_vehicle = True
        start = st.translational(self.origin_enu_m).pos_enu_m
        dist = math.dist(start, init)
        self.needs_transfer = dist > s.settle_tolerance_m
        self.start_scn = start
        self.info.update(
            origin_local_enu_m=list(self.origin_enu_m),
            landed_start=self.landed_start,
            transfer=self.needs_transfer,
            start_scenario_enu_m=list(start),
        )
        self.log(
            "plan",
            f"scenario origin {how}; start {dist:.2f} m from the initial position"
            + (", taking off / transferring first" if self.needs_transfer else ""),
        )
        if self.needs_transfer:
            lo = [min(cfg.bounds.lower_m[i], start[i] - TRANSFER_MARGIN_M) for i in range(3)]
            hi = [max(cfg.bounds.upper_m[i], start[i] + TRANSFER_MARGIN_M) for i in range(3)]
            self.transfer_bounds = PositionBounds(tuple(lo), tuple(hi), cfg.bounds.form)
            from dataclasses import replace

            self.params_transfer = replace(self.params_scn, bounds=self.transfer_bounds)
            v = s.transfer_speed_m_s
            self.transfer_s = max(2.0, 1.875 * dist / v)  # quintic: peak speed = 1.875 d / T
            yaw0 = st.yaw_enu_rad
            yaw1 = yaw0 + frames.wrap_pi(cfg.initial_yaw_enu_rad - yaw0)
            self.transfer_ref = Blend(Hover(tuple(start), yaw0), Hover(tuple(init), yaw1), 0.0, self.transfer_s)
        else:
            self.transfer_s = 0.0
        if s.blend_s > 0:
            self.scenario_ref = Blend(Hover(tuple(init), cfg.initial_yaw_enu_rad), cfg.reference, 0.0, s.blend_s)
        else:
            self.scenario_ref = cfg.reference
        ap = self.autopilot
        if hb.armed and ap.is_offboard(hb.custom_mode):
            raise _Abort(
                Outcome.REFUSED, f"vehicle is already armed in {ap.offboard_name}: switch it to a hold mode first"
            )
        steps = [
            st_
            for st_ in ap.engage_order
            if not (st_ == "arm" and hb.armed) and not (st_ == "offboard" and ap.is_offboard(hb.custom_mode))
        ]
        if not steps:
            steps = ["offboard"]
        self._engage_steps = steps

    # -- 5..6: the streaming loop ---------------------------------------------------------------
    def _loop(self) -> None:
        link, s = self.link, self.s
        ap = self.autopilot
        hb = link.connection.vehicle
        skip_prestream = hb.armed and ap.applies_setpoints_in(hb.custom_mode)
        if skip_prestream:
            self.log(
                "prestream",
                f"{ap.name} applies setpoints in {ap.mode_name(hb.custom_mode)}: no pre-stream, "
                "engaging with the controller's first setpoint",
            )
            self.phase = Phase.ENGAGE
        else:
            self.phase = Phase.PRESTREAM
            self.log(
                "prestream",
                f"streaming hold setpoints for {s.prestream_s:g} s before "
                + " and ".join("arming" if x == "arm" else f"{ap.offboard_name}" for x in self._engage_steps),
            )
        self._streaming = True
        period = self.dt_s
        next_deadline = self.clock()
        while True:
            t_wait = self.clock()
            link_error = None
            try:
                if s.pacing is Pacing.LOCKSTEP:
                    fresh = self._wait_fresh_lockstep()
                else:
                    next_deadline += period
                    now = self.clock()
                    if next_deadline < now - period:
                        self.timing.overruns += 1
                        next_deadline = now
                    self._sleep_until(next_deadline)
                    fresh = True
            except LinkError as exc:
                link_error, fresh = str(exc), False
            now = self.clock()
            state = link.telemetry.snapshot()
            try:
                if link_error is not None:
                    raise _FaultRaised(
                        Fault.LOST_HEARTBEAT,
                        link_error,
                        self._rel(link.connection.vehicle.rx_s) if link.connection.vehicle else None,
                    )
                self._check_faults(state, now, fresh, t_wait)
                done = self._cycle(state, now)
            except _FaultRaised as f:
                self._on_fault(f, now)
                return
            if done:
                return

    def _sleep_until(self, deadline: float) -> None:
        link = self.link
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0:
                link.poll(0.0)
                return
            if remaining > SPIN_S + 0.0001:
                link.poll(remaining - SPIN_S)
            else:
                link.poll(0.0)
                while self.clock() < deadline:  # the last few hundred microseconds: spin
                    pass

    def _wait_fresh_lockstep(self) -> bool:
        telem = self.link.telemetry
        last = self._last_state
        return self.link.wait_for(
            lambda: telem.is_newer_than(last) or self._signal is not None, self.s.telemetry_max_age_s, step_s=0.005
        )

    def _check_faults(self, state: VehicleState | None, now: float, fresh: bool, t_wait: float) -> None:
        self._check_signal()
        link, s, ap = self.link, self.s, self.autopilot
        if link.connection.dead:
            raise _FaultRaised(
                Fault.LOST_HEARTBEAT,
                "the vehicle closed the connection",
                self._rel(link.connection.vehicle.rx_s) if link.connection.vehicle else None,
            )
        hb_age = link.connection.heartbeat_age_s(now)
        if hb_age > self.heartbeat_timeout_s:
            raise _FaultRaised(
                Fault.LOST_HEARTBEAT,
                f"no HEARTBEAT for {hb_age:.2f} s (limit {self.heartbeat_timeout_s:g} s)",
                self._rel(link.connection.vehicle.rx_s),
            )
        if state is None or not fresh:
            last = self._rel(state.position.rx_s) if state is not None else None
            raise _FaultRaised(Fault.STALE_TELEMETRY, f"no fresh state for {s.telemetry_max_age_s:g} s", last)
        age_pos, age_att = state.ages_s(now)
        age = max(age_pos, age_att)
        if age > s.telemetry_max_age_s:
            rx = min(state.position.rx_s, state.attitude.rx_s)
            raise _FaultRaised(
                Fault.STALE_TELEMETRY,
                f"newest state is {age:.3f} s old (limit {s.telemetry_max_age_s:g} s)",
                self._rel(rx),
            )
        if self._confirmed_s is not None:
            hb = link.connection.vehicle
            if hb.rx_s > self._confirmed_s + MODE_GRACE_S:
                if not ap.is_offboard(hb.custom_mode):
                    raise _FaultRaised(
                        Fault.LEFT_OFFBOARD, f"vehicle switched to {ap.mode_name(hb.custom_mode)}", self._rel(hb.rx_s)
                    )
                if not hb.armed:
                    raise _FaultRaised(Fault.LEFT_OFFBOARD, "vehicle disarmed", self._rel(hb.rx_s))

    def _cycle(self, state: VehicleState, now: float) -> bool:
        """One control period; True when the flight is over (hand-over next)."""
        t0 = time.perf_counter()
        c0 = time.thread_time()
        t = self._flight_clock(state)
        if self.phase is Phase.PRESTREAM:
            if self._prestream_t0 is None:
                self._prestream_t0 = t
            sp = self._safe_setpoint(state)
            self._send(sp, now)
            if t - self._prestream_t0 >= self.s.prestream_s:
                self.phase = Phase.ENGAGE
                self.log("engage", f"pre-stream done ({t - self._prestream_t0:.2f} s)")
            self._last_state = state
            return False
        if self.phase is Phase.ENGAGE:
            started = self._engage(state, t, now)
            if not started:
                self._send(self._safe_setpoint(state), now)
                self._last_state = state
                return False
        # flying (the flight may have started in this very cycle)
        if not self._check_engage_confirmation(state, t):
            self._send(self._safe_setpoint(state), now)
            self._last_state = state
            return False
        sp, row, finished = self._control(state, t, now)
        if finished:
            self.rows.append(row)
            return True
        t_sent = self._send(sp, now)
        compute = self._t_encoded - t0
        self.timing.compute_s.append(compute)
        self.timing.compute_cpu_s.append(self._c_encoded - c0)
        self.timing.send_s.append(t_sent - self._t_encoded)
        age = max(state.ages_s(now))
        self.timing.telemetry_age_s.append(age)
        self.rows.append(row + (compute,))
        self._last_state = state
        self._status(state, t)
        return False

    def _safe_setpoint(self, state: VehicleState) -> AttitudeSetpoint:
        if self.landed_start:
            return hold_setpoint(level_attitude_enu(state.yaw_enu_rad), 0.0)
        return hold_setpoint(state.R_enu_from_flu, self.thrust_model.hover_thrust_norm)

    def _send(self, sp: AttitudeSetpoint, now: float) -> float:
        """Encode and send; returns perf_counter() after the send (self._t_encoded: before it)."""
        c = self.link.connection
        buf = c.pack(encode(c.mav, sp, c.target_system, c.target_component, c.time_boot_ms()))
        self._t_encoded = time.perf_counter()
        self._c_encoded = time.thread_time()
        c.write(buf)
        t_sent = time.perf_counter()
        c.counters.setpoints_sent += 1
        if self.phase in FLYING and self._last_send_s is not None:
            self.timing.periods_s.append(now - self._last_send_s)
        self._last_send_s = now
        return t_sent

    # -- engage -------------------------------------------------------------------------------
    def _submit(self, step: str) -> Command:
        link, ap = self.link, self.autopilot
        self._engage_step = step
        if step == "arm":
            self._armed_by_us = True
            return link.commands.arm(True)
        return link.commands.set_mode(ap.offboard_mode)

    def _step_state_ok(self, step: str) -> bool:
        hb = self.link.connection.vehicle
        if step == "arm":
            return hb.armed
        return self.autopilot.is_offboard(hb.custom_mode)

    def _engage(self, state: VehicleState, t: float, now: float) -> bool:
        """Advance the engage steps; True when the last one was sent (the flight starts now)."""
        cmd = self._engage_cmd
        if cmd is not None:
            if not cmd.done:
                return False
            self._resolve_step(cmd, now)
        if now < self._engage_retry_at:
            return False
        step = self._engage_steps.pop(0)
        self._engage_cmd = self._submit(step)
        self.log("engage", f"sent {self._engage_cmd.name}")
        if not self._engage_steps:
            self._start_flight(state, t)
            return True
        return False

    def _resolve_step(self, cmd: Command, now: float) -> None:
        """A finished engage command: confirmed, retried, or the flight is refused."""
        step = self._engage_step
        if cmd.accepted:
            self.log(
                "engage", f"{cmd.name} accepted ({1e3 * (cmd.ack_s - cmd.first_sent_s):.0f} ms, attempt {cmd.attempts})"
            )
            self._engage_cmd = None
            return
        if cmd.timed_out and self._step_state_ok(step):
            self.log("engage", f"{cmd.name}: no ACK, confirmed by the heartbeat")
            self._engage_cmd = None
            return
        if cmd.result is CommandResult.TEMPORARILY_REJECTED and self._engage_temp_rejects < ENGAGE_TEMP_REJECT_RETRIES:
            self._engage_temp_rejects += 1
            self.log("engage", f"{cmd.name} temporarily rejected{self._vehicle_says(cmd)}; retrying")
            self._engage_cmd = None
            self._engage_steps.insert(0, step)
            self._engage_retry_at = now + cmd.retry_s
            return
        what = "arm" if step == "arm" else f"switch to {self.autopilot.offboard_name}"
        hint = self.link.connection.signing_hint() if cmd.timed_out else ""
        raise _Abort(Outcome.REFUSED, f"vehicle refused to {what}: {cmd.describe()}{self._vehicle_says(cmd)}{hint}")

    def _vehicle_says(self, cmd: Command) -> str:
        texts = self.link.telemetry.recent_text(cmd.first_sent_s - 0.05)
        return f' ({self.autopilot.name}: "{texts[-1]}")' if texts else ""

    def _check_engage_confirmation(self, state: VehicleState, t: float) -> bool:
        """Resolve the last engage command once answered. False when it was temporarily rejected:
        the flight is called off (the vehicle never flew it) until the step is resent."""
        cmd = self._engage_cmd
        if cmd is None or not cmd.done:
            return True
        attempts = cmd.attempts
        now = self.clock()
        self._resolve_step(cmd, now)  # raises _Abort when refused
        if self._engage_steps:
            self.phase = Phase.ENGAGE
            self._flight_t0 = None
            self.rows.clear()
            return False
        self._confirmed_s = cmd.ack_s if cmd.ack_s is not None else now
        self.info["engaged_attempts"] = attempts
        if attempts > 1:
            # an earlier attempt may have been lost: restart the flight clock at confirmation
            self.log("engage", f"confirmed on attempt {attempts}: restarting the flight clock")
            self._start_flight(state, t)
        return True

    def _start_flight(self, state: VehicleState, t: float) -> None:
        self._flight_t0 = t
        self._prev_tf = None
        self.adaptive = PositionAdaptiveState()
        self.rows.clear()
        self._settled_since = None
        if self.needs_transfer:
            self.phase = Phase.TRANSFER
            self.log("fly", f"flight started: transfer to the initial position over {self.transfer_s:.1f} s")
        else:
            self.phase = Phase.SCENARIO
            self._scenario_t0 = 0.0
            if self._anchored_at_vehicle:
                # re-anchor on the state the flight starts from (the autopilot's hold drifts a little
                # during the pre-stream): the scenario starts exactly at its initial position
                p, init = state.pos_enu_m, self.cfg.initial_position_enu_m
                self.origin_enu_m = (p[0] - init[0], p[1] - init[1], p[2] - init[2])
                self.info["origin_local_enu_m"] = list(self.origin_enu_m)
            st = state.translational(self.origin_enu_m)
            off = math.dist(st.pos_enu_m, self.cfg.initial_position_enu_m)
            self.log(
                "fly",
                f"flight started: scenario for {self.s.duration_s:g} s, from {1e3 * off:.1f} mm off the "
                f"initial position at {1e3 * math.hypot(*st.vel_enu_m_s):.1f} mm/s",
            )

    # -- the control law --------------------------------------------------------------------------
    def _control(self, state: VehicleState, t: float, now: float):
        """(setpoint, record row, finished) for this cycle."""
        tf = t - self._flight_t0  # flight time
        st = state.translational(self.origin_enu_m)
        finished = False
        if self.phase is Phase.TRANSFER or self.phase is Phase.SETTLE:
            ref = self.transfer_ref.sample(tf)
            params = self.params_transfer
            if self.phase is Phase.TRANSFER and tf >= self.transfer_s:
                self.phase = Phase.SETTLE
                self._phase_t0 = tf
                self.log("fly", "transfer done, settling")
            if self.phase is Phase.SETTLE:
                err = math.dist(st.pos_enu_m, ref.pos_enu_m)
                speed = math.hypot(*st.vel_enu_m_s)
                if err < self.s.settle_tolerance_m and speed < SETTLE_SPEED_M_S:
                    self._settled_since = self._settled_since if self._settled_since is not None else tf
                else:
                    self._settled_since = None
                timed_out = tf - self._phase_t0 > self.s.settle_timeout_s
                if (self._settled_since is not None and tf - self._settled_since >= SETTLE_HOLD_S) or timed_out:
                    if timed_out:
                        self.log(
                            "fly",
                            f"not settled within {self.s.settle_timeout_s:g} s (error {err:.3f} m); "
                            "starting the scenario anyway",
                        )
                    self.phase = Phase.SCENARIO
                    self._scenario_t0 = tf
                    self.log("fly", f"scenario started for {self.s.duration_s:g} s")
        if self.phase is Phase.SCENARIO:
            ts = tf - self._scenario_t0
            if ts >= self.s.duration_s - 1e-9:
                finished = True
            ref = self.scenario_ref.sample(ts)
            params = self.params_scn
        try:
            cmd, adaptive, diag = self.step_fn(st, ref, params, self.adaptive, self._control_dt(tf))
            sp = setpoint_from_command(
                cmd, self.thrust_model, self.thrust_range, max_tilt_rad=self.cfg.limits.max_tilt_rad
            )
        except OutOfBoundsError as exc:
            # keep the state that ended the flight in the record: it is the bound violation
            self.rows.append(self._state_only_row(state, tf, st, ref, now))
            raise _FaultRaised(Fault.OUT_OF_BOUNDS, f"state outside the bounds' domain: {exc}") from None
        except (NonFiniteCommandError, InvalidSetpointError, ValueError, ArithmeticError) as exc:
            raise _FaultRaised(Fault.NON_FINITE, f"{type(exc).__name__}: {exc}") from None
        self.adaptive = adaptive
        roll, pitch, yaw = frames.euler_zyx_from_matrix(state.R_enu_from_flu)
        age_pos, age_att = state.ages_s(now)
        nan = math.nan
        rate = sp.rate_frd_rad_s or (nan, nan, nan)
        row = (
            tf,
            *st.pos_enu_m,
            *st.vel_enu_m_s,
            *ref.pos_enu_m,
            roll,
            pitch,
            yaw,
            ref.yaw_enu_rad,
            cmd.thrust_n,
            nan,
            nan,
            nan,
            *adaptive.eta_hat_m_s2,
            *adaptive.disturbance_hat_m_s2,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            float(diag.tilt_limited),
            PHASE_CODE[self.phase],
            state.t_vehicle_s,
            *sp.q_wxyz_ned_frd,
            sp.thrust_norm,
            *rate,
            age_pos,
            age_att,
        )
        if finished:
            row = row + (0.0,)
        return sp, row, finished

    def _state_only_row(self, state: VehicleState, tf: float, st, ref, now: float) -> tuple:
        """A record row with the state and reference of this cycle and no command (NaN)."""
        roll, pitch, yaw = frames.euler_zyx_from_matrix(state.R_enu_from_flu)
        age_pos, age_att = state.ages_s(now)
        nan = math.nan
        a = self.adaptive
        return (
            tf,
            *st.pos_enu_m,
            *st.vel_enu_m_s,
            *ref.pos_enu_m,
            roll,
            pitch,
            yaw,
            ref.yaw_enu_rad,
            nan,
            nan,
            nan,
            nan,
            *a.eta_hat_m_s2,
            *a.disturbance_hat_m_s2,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            PHASE_CODE[self.phase],
            state.t_vehicle_s,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            nan,
            age_pos,
            age_att,
            nan,
        )

    def _control_dt(self, tf: float) -> float:
        """Time since the state last used (vehicle clock): the adaptive laws integrate over what
        really elapsed; 0 when the same sample is used twice (no new information)."""
        prev = self._prev_tf
        self._prev_tf = tf
        if prev is None:
            return self.dt_s
        dt = tf - prev
        if dt < -1e-9:
            raise _FaultRaised(Fault.STALE_TELEMETRY, f"the vehicle's clock went back by {-dt:.3f} s")
        return min(max(dt, 0.0), self.s.telemetry_max_age_s)

    def _status(self, state: VehicleState, t: float) -> None:
        if self.display is None:
            return
        tf = t - self._flight_t0
        row = self.rows[-1]
        err = math.dist(row[1:4], row[7:10])
        ts = tf - self._scenario_t0 if self._scenario_t0 is not None else None
        self.display.status(
            {
                "phase": self.phase.value,
                "flight_s": tf,
                "scenario_s": ts,
                "duration_s": self.s.duration_s,
                "error_m": err,
                "thrust_norm": row[37],
                "age_s": max(row[41], row[42]),
            }
        )

    # -- faults and hand-over -------------------------------------------------------------------
    def _stop_streaming(self) -> None:
        self._streaming = False

    def _on_fault(self, f: _FaultRaised, now: float) -> None:
        engaged = self.phase in FLYING or (self.phase is Phase.ENGAGE and self._flight_t0 is not None)
        self._stop_streaming()
        detected = self._rel(now)
        phase = self.phase.value
        if not engaged:
            action = "stopped streaming (not engaged)"
            if (
                self._armed_by_us
                and self.landed_start
                and self.link.connection.vehicle
                and self.link.connection.vehicle.armed
            ):
                self.link.commands.arm(False)
                action += "; disarm sent"
            self._fault = FaultReport(
                f.fault, f.detail, phase, detected, action, self._rel(self.clock()), f.last_good_s
            )
            self.log("failsafe", f"{f.fault.value} during {phase}: {f.detail} -> {action}")
            outcome = Outcome.INTERRUPTED if f.fault is Fault.INTERRUPTED else Outcome.FAILSAFE
            raise _Abort(outcome, f"{f.fault.value.replace('_', ' ')} before the flight: {f.detail}")
        mode = None
        if f.fault is Fault.LEFT_OFFBOARD or self.s.failsafe_action == "stop_streaming":
            action = "stopped streaming"
            if f.fault is not Fault.LEFT_OFFBOARD:
                action += f" ({self.autopilot.name}'s own offboard-loss failsafe acts)"
        else:
            mode = self.autopilot.land_mode if self.s.failsafe_action == "land" else self.autopilot.hold_mode
            best_effort = f.fault is Fault.LOST_HEARTBEAT
            self.link.commands.set_mode(mode)
            action = f"stopped streaming, sent {self.autopilot.mode_name(mode)}" + (
                " (best effort)" if best_effort else ""
            )
        action_s = self._rel(self.clock())
        self._fault = FaultReport(f.fault, f.detail, phase, detected, action, action_s, f.last_good_s)
        self.log(
            "failsafe",
            f"{f.fault.value} during {phase}: {f.detail} -> {action} "
            f"({1e3 * (action_s - detected):.1f} ms after detection)",
        )
        if mode is not None and f.fault is not Fault.LOST_HEARTBEAT:
            self._fault.confirmed = self._confirm_mode(mode)
        elif mode is not None:
            self.link.poll(0.2)
        self._restore_params()
        outcome = Outcome.INTERRUPTED if f.fault is Fault.INTERRUPTED else Outcome.FAILSAFE
        raise _Abort(outcome, f"failsafe: {f.fault.value.replace('_', ' ')}: {f.detail}; {action}")

    def _confirm_mode(self, mode: int) -> bool:
        """Wait (streaming nothing) until the vehicle reports `mode`; falls back where one exists."""
        ap, link = self.autopilot, self.link
        self.phase = Phase.HANDOVER
        cmd = link.commands.newest(mav.MAV_CMD_DO_SET_MODE)
        t0 = self.clock()

        def shows() -> bool:
            return link.connection.vehicle.rx_s > t0 and ap.same_mode(link.connection.vehicle.custom_mode, mode)

        link.wait_for(lambda: (cmd is not None and cmd.done) or shows(), HANDOVER_CONFIRM_S)
        ok = (cmd is not None and cmd.accepted) or shows()
        if not ok:
            fallback = ap.fallback_hold_mode() if mode == ap.hold_mode else None
            refusal = cmd.describe() if cmd is not None else "no answer"
            if fallback is not None:
                self.log("handover", f"{ap.mode_name(mode)} refused ({refusal}); trying {ap.mode_name(fallback)}")
                link.commands.set_mode(fallback)
                return self._confirm_mode(fallback)
            self.log("handover", f"{ap.mode_name(mode)} not confirmed ({refusal})")
            return False
        self.log("handover", f"vehicle in {ap.mode_name(mode)}")
        return True

    def _restore_params(self) -> None:
        if self._guid_options_orig is not None:
            req = self.link.params.set("GUID_OPTIONS", self._guid_options_orig, mav.MAV_PARAM_TYPE_INT32)
            self.link.wait_for(lambda: req.done, 2.0)
            self.log(
                "param",
                f"GUID_OPTIONS restored to {self._guid_options_orig:g}"
                if self.link.params.settle(req).ok
                else "GUID_OPTIONS could not be restored",
            )
            self._guid_options_orig = None

    def _end(self) -> tuple[Outcome, str]:
        """7: the flight is over: hold or land."""
        s, ap, link = self.s, self.autopilot, self.link
        self._stop_streaming()
        mode = ap.land_mode if s.end_action == "land" else ap.hold_mode
        link.commands.set_mode(mode)
        self.log("handover", f"flight complete; stopped streaming, sent {ap.mode_name(mode)}")
        confirmed = self._confirm_mode(mode)
        if not confirmed:
            self._restore_params()
            return Outcome.FAILSAFE, f"flight complete, but the vehicle did not confirm {ap.mode_name(mode)}"
        final_mode = link.connection.vehicle.custom_mode if link.connection.vehicle else mode
        if s.end_action == "land" or ap.same_mode(final_mode, ap.land_mode):
            if not self._wait_landed():
                self._restore_params()
                return Outcome.FAILSAFE, f"flight complete, but landing not confirmed within {s.land_timeout_s:g} s"
        self._restore_params()
        return Outcome.COMPLETED, "flight complete"

    def _wait_landed(self) -> bool:
        link = self.link
        t0 = self.clock()
        landed_at = None
        disarm_sent = False
        while self.clock() - t0 < self.s.land_timeout_s:
            link.poll(0.05)
            if self._signal is not None:
                self.log("handover", "interrupted while landing; the vehicle keeps landing on its own")
                return False
            hb = link.connection.vehicle
            landed = link.telemetry.status.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
            if landed and not hb.armed:
                self.log("handover", f"landed and disarmed ({self.clock() - t0:.1f} s)")
                return True
            if landed and landed_at is None:
                landed_at = self.clock()
            if landed and hb.armed and not disarm_sent and self.clock() - landed_at > 5.0:
                link.commands.arm(False)
                disarm_sent = True
                self.log("handover", "landed but still armed after 5 s: disarm sent")
        return False


__all__ = ["Runner", "RunnerSettings", "FlightResult", "Pacing", "Phase", "Fault", "Outcome", "EXIT_CODES"]
