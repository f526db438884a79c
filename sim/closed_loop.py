"""In-process closed loop for fast studies: the outer law at outer_hz holding its command over the
airframe (inner law at inner_hz, RK4 plant at plant_hz), exactly the structure of the MAVLink
loop but without the wire. Records one row per outer period.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from offboard.config.types import Config
from offboard.control.barrier import OutOfBoundsError, PositionBounds
from offboard.control.compensation import CompensatedOuterLoop
from offboard.control.corridor import with_corridor
from offboard.control.latency import LatencyAwareOuterLoop
from offboard.control.linalg import Vec3
from offboard.control.outer_loop import Method, NonFiniteCommandError, OuterParams, outer_step
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import AttitudeThrustCommand, TranslationalState
from offboard.conversions.frames import euler_zyx_from_matrix, matrix_from_euler_zyx
from offboard.records.record import COLUMNS, Record
from sim.airframe import Airframe, AirframeRates
from sim.dynamics import PlantState
from sim.inner_loop_model import InnerLoopModelParams
from sim.link_impairment import ARRIVAL_TOLERANCE_S, ImpairedLink, LinkImpairment


@dataclass
class RunResult:
    method: Method
    record: Record
    diverged: bool = False
    diverged_at_s: float | None = None
    divergence_reason: str = ""  # why it ended early (a divergence or a link failsafe), "" if it did not
    wall_time_s: float = 0.0
    failsafe: bool = False  # ended by a link failsafe (sim.link_impairment), at diverged_at_s


def initial_plant_state(cfg: Config) -> PlantState:
    return PlantState(
        cfg.initial_position_enu_m,
        (0.0, 0.0, 0.0),
        matrix_from_euler_zyx(0.0, 0.0, cfg.initial_yaw_enu_rad),
        (0.0, 0.0, 0.0),
    )


def identified_inner_loop(cfg: Config) -> InnerLoopModelParams | None:
    """The identified inner loop the airframe flies instead of the paper's law, or None: [vehicle]
    inner_loop = identified, or auto (the default) and the config has an [inner_loop] table."""
    choice = cfg.tables["vehicle"]["inner_loop"]
    if choice == "paper" or (choice == "auto" and "inner_loop" not in cfg.given_sections):
        return None
    return InnerLoopModelParams.from_table(
        cfg.tables["inner_loop"], cfg.tables["vehicle"]["max_thrust_n"], cfg.plant.mass_kg, cfg.plant.gravity_m_s2
    )


def outer_law(cfg: Config, params: OuterParams) -> Callable[..., tuple]:
    """step(t_s, state, adaptive, dt, sampled_s) of the outer loop (sampled_s: the state's own
    time, t_s less its age): `outer_step`, or with [compensation] the compensated loop
    (offboard.control.compensation), or with [latency] aware = true the latency-aware loop
    (offboard.control.latency), which predicts from sampled_s."""
    comp = cfg.compensation
    corridor = cfg.corridor
    g = cfg.model.gravity_m_s2
    if corridor is not None:  # the bounds at t (the config refuses a corridor with [compensation])
        return lambda t, st, adaptive, dt, sampled_s=None: outer_step(
            st, cfg.reference.sample(t), with_corridor(params, corridor, t), adaptive, dt
        )
    if cfg.latency is not None and cfg.latency.aware:  # (the config refuses it with [compensation])
        aware = LatencyAwareOuterLoop(cfg.latency, (0.0, 0.0, g))
        return lambda t, st, adaptive, dt, sampled_s=None: aware.step(
            t, t if sampled_s is None else sampled_s, st, cfg.reference.sample, params, adaptive, dt
        )
    if comp is None:
        return lambda t, st, adaptive, dt, sampled_s=None: outer_step(st, cfg.reference.sample(t), params, adaptive, dt)
    loop = CompensatedOuterLoop(comp, 0.0, (0.0, 0.0, g))
    return lambda t, st, adaptive, dt, sampled_s=None: loop.step(t, st, cfg.reference.sample, params, adaptive, dt)


EstimateOf = Callable[[float, PlantState], TranslationalState]


class _DirectWire:
    """The law sees this tick's state and the vehicle holds its command for the whole period."""

    def __init__(self, estimate: EstimateOf | None):
        self.estimate = estimate

    def seen(self, k: int, t: float, s: PlantState) -> tuple[TranslationalState, float, str]:
        """(the state the law sees, its time, why the flight ends here or "")."""
        if self.estimate is None:
            return TranslationalState(s.pos_enu_m, s.vel_enu_m_s), t, ""
        return self.estimate(t, s), t, ""

    def advance(self, airframe: Airframe, k: int, cmd, dt: float) -> str:
        airframe.advance(cmd, dt)
        return ""


class _ImpairedWire:
    """The law sees the telemetry sample the impaired link has delivered (sim.link_impairment),
    and the vehicle switches to each setpoint at the inner period it arrives in; the runner's
    stale-telemetry hold and the autopilot's offboard-loss timeout end the flight (a failsafe)."""

    def __init__(self, cfg: Config, impairment: LinkImpairment, dt: float, n_ticks: int):
        hover = AttitudeThrustCommand(
            cfg.model.mass_kg * cfg.model.gravity_m_s2, matrix_from_euler_zyx(0.0, 0.0, cfg.initial_yaw_enu_rad)
        )
        self.link = ImpairedLink(impairment, dt, n_ticks, hover)
        self.initial = TranslationalState(cfg.initial_position_enu_m, (0.0, 0.0, 0.0))
        self.history: list[TranslationalState] = []  # the true state at every tick so far
        # [latency] worst_age_s: a sample older than the margin was computed for ends the flight
        # as the runner's failsafe does (offboard.runner.monitor), not as a silent crossing
        self.worst_age_s = math.inf if cfg.latency is None else cfg.latency.worst_age_s

    def seen(self, k: int, t: float, s: PlantState) -> tuple[TranslationalState, float, str]:
        self.history.append(TranslationalState(s.pos_enu_m, s.vel_enu_m_s))
        sample, age_s = self.link.telemetry_at(k)
        if age_s > self.link.imp.stale_telemetry_s + ARRIVAL_TOLERANCE_S:
            return self.initial, t, f"failsafe: telemetry {age_s * 1e3:.0f} ms old (the runner holds)"
        if age_s > self.worst_age_s + ARRIVAL_TOLERANCE_S:
            return (
                self.initial,
                t,
                (
                    f"failsafe: telemetry {age_s * 1e3:.0f} ms old, beyond latency.worst_age_s "
                    f"{self.worst_age_s * 1e3:.0f} ms (the runner holds)"
                ),
            )
        return (self.history[sample] if sample >= 0 else self.initial), self.link.sampled_s, ""

    def advance(self, airframe: Airframe, k: int, cmd, dt: float) -> str:
        self.link.send(k, cmd)
        inner_dt = 1.0 / airframe.rates.inner_hz
        for m in range(airframe.inner_steps_for(dt)):
            t = k * dt + m * inner_dt
            held = self.link.command_at(t)
            if t - self.link.command_received_s > self.link.imp.setpoint_timeout_s + ARRIVAL_TOLERANCE_S:
                gap_ms = (t - self.link.command_received_s) * 1e3
                return f"failsafe: no setpoint for {gap_ms:.0f} ms (the autopilot's offboard loss)"
            airframe.inner_step(held)
        return ""


def run(
    cfg: Config,
    method: Method,
    progress: Callable[[float], None] | None = None,
    estimate: EstimateOf | None = None,
    impairment: LinkImpairment | None = None,
) -> RunResult:
    """Fly cfg's scenario with `method` for cfg.duration_s; stops early on divergence. The airframe
    flies the paper's inner law, or the identified inner loop (see identified_inner_loop). The law
    sees the true state, or `estimate(t, truth)` when given (a replayed estimate error,
    sim.estimate_velocity.RecordedEstimateError), or what an impaired link delivers
    (`impairment`, sim.link_impairment); the record keeps the truth."""
    wall0 = time.perf_counter()
    params = cfg.outer_params(method)
    airframe = Airframe(
        cfg.plant,
        cfg.attitude,
        AirframeRates(cfg.rates.inner_hz, cfg.rates.plant_hz),
        initial_plant_state(cfg),
        0.0,
        identified_inner_loop(cfg),
    )
    step = outer_law(cfg, params)
    dt = 1.0 / cfg.rates.outer_hz
    n_steps = int(round(cfg.duration_s * cfg.rates.outer_hz))
    wire = _wire(cfg, estimate, impairment, dt, n_steps + 1)
    adaptive = PositionAdaptiveState()
    record = Record(COLUMNS)
    result = RunResult(method, record)
    every = max(1, n_steps // 50)
    far_lo, far_hi = _lost_box(cfg.bounds)
    for k in range(n_steps + 1):
        t = k * dt
        if cfg.corridor is not None:
            far_lo, far_hi = _lost_box(cfg.corridor.bounds_at(t))
        s = airframe.state
        ref = cfg.reference.sample(t)
        reason = _lost_reason(airframe, s, far_lo, far_hi)
        if not reason:
            seen, sampled_s, reason = wire.seen(k, t, s)
        if not reason:
            cmd, adaptive, diag, reason = _law(step, t, seen, adaptive, dt, sampled_s)
        if reason:
            _end(result, t, reason)
            record.append(_divergence_row(t, s, ref, airframe.is_finite()))
            break
        record.append(_row(t, s, ref, cmd, airframe, adaptive, diag.tilt_limited))
        if k == n_steps:
            break
        try:
            reason = wire.advance(airframe, k, cmd, dt)
        except (ArithmeticError, ValueError) as exc:  # the same in the plant's integration
            reason = f"numerical failure in the plant ({type(exc).__name__}: {exc})"
        if reason:
            _end(result, t + dt, reason)
            break
        if progress is not None and k % every == 0:
            progress(k / n_steps)
    if progress is not None:
        progress(1.0)
    result.wall_time_s = time.perf_counter() - wall0
    return result


def _wire(cfg: Config, estimate, impairment, dt: float, n_ticks: int) -> _DirectWire | _ImpairedWire:
    if impairment is None or impairment.is_ideal:
        return _DirectWire(estimate)
    if estimate is not None:
        raise ValueError("an impaired link and a replayed estimate together are not modelled")
    return _ImpairedWire(cfg, impairment, dt, n_ticks)


def _lost_reason(airframe: Airframe, s: PlantState, far_lo: Vec3, far_hi: Vec3) -> str:
    if not airframe.is_finite():
        return "non-finite state"
    if not all(far_lo[i] < s.pos_enu_m[i] < far_hi[i] for i in range(3)):
        return "position a whole bounds width outside the bounds"
    return ""


def _law(
    step, t: float, seen: TranslationalState, adaptive: PositionAdaptiveState, dt: float, sampled_s: float
) -> tuple:
    """(command, adaptive state, diagnostics, "") of one outer step, or (None, adaptive, None, why
    the law failed): a law that leaves its domain or overflows ends the flight as a divergence."""
    try:
        # a state of this tick needs no time of its own (the law's own default: a wrapped law may
        # take the four arguments alone)
        args = (t, seen, adaptive, dt) if sampled_s == t else (t, seen, adaptive, dt, sampled_s)
        cmd, adaptive, diag = step(*args)
    except OutOfBoundsError as exc:
        return None, adaptive, None, f"state outside the bounds' domain ({exc})"
    except NonFiniteCommandError as exc:
        return None, adaptive, None, str(exc)
    except (ArithmeticError, ValueError) as exc:  # an overflow in the law is a divergence, not a crash
        return None, adaptive, None, f"numerical failure in the law ({type(exc).__name__}: {exc})"
    return cmd, adaptive, diag, ""


def _end(result: RunResult, t: float, reason: str) -> None:
    """The flight ended early: a link failsafe, or a divergence."""
    if reason.startswith("failsafe"):
        result.failsafe = True
    else:
        result.diverged = True
    result.diverged_at_s, result.divergence_reason = t, reason


def _lost_box(bounds: PositionBounds) -> tuple[Vec3, Vec3]:
    """PD has no barrier, so leaving the bounds is a violation, not the end; a vehicle a whole box
    width beyond them (a moving corridor's at that instant) is lost, and that counts as divergence
    for every method."""
    lo, hi = bounds.lower_m, bounds.upper_m
    far_lo = (lo[0] - (hi[0] - lo[0]), lo[1] - (hi[1] - lo[1]), lo[2] - (hi[2] - lo[2]))
    far_hi = (hi[0] + (hi[0] - lo[0]), hi[1] + (hi[1] - lo[1]), hi[2] + (hi[2] - lo[2]))
    return far_lo, far_hi


def _row(t, s: PlantState, ref, cmd, airframe: Airframe, adaptive: PositionAdaptiveState, tilt_limited: bool) -> tuple:
    """One record row (offboard.records.record.COLUMNS) of a step that made a command."""
    roll, pitch, yaw = euler_zyx_from_matrix(s.R_enu_from_flu)
    tau = airframe.last_torque_flu_n_m
    aa = airframe.attitude_adaptive
    return (
        t, *s.pos_enu_m, *s.vel_enu_m_s, *ref.pos_enu_m, roll, pitch, yaw, ref.yaw_enu_rad,
        cmd.thrust_n, *tau, *adaptive.eta_hat_m_s2, *adaptive.disturbance_hat_m_s2,
        *aa.eta_hat_n_m, *aa.torque_hat_n_m, float(tilt_limited),
    )  # fmt: skip


def _divergence_row(t, s: PlantState, ref, finite: bool) -> tuple:
    """The row of the state that ended the run (it shows the violation); no command was made."""
    nan = math.nan
    roll, pitch, yaw = euler_zyx_from_matrix(s.R_enu_from_flu) if finite else (nan,) * 3
    return (t, *s.pos_enu_m, *s.vel_enu_m_s, *ref.pos_enu_m, roll, pitch, yaw, ref.yaw_enu_rad,
            *([nan] * (len(COLUMNS) - 14)))  # fmt: skip
