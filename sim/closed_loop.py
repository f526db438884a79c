"""In-process closed loop for fast studies: the outer law at outer_hz holding its command over the
airframe (inner law at inner_hz, RK4 plant at plant_hz), exactly the structure of the MAVLink
loop but without the wire. Records one row per outer period.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from offboard.config import Config
from offboard.control.barrier import OutOfBoundsError, PositionBounds
from offboard.control.compensation import CompensatedOuterLoop
from offboard.control.corridor import with_corridor
from offboard.control.linalg import Vec3
from offboard.control.outer_loop import Method, NonFiniteCommandError, OuterParams, outer_step
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import TranslationalState
from offboard.frames import euler_zyx_from_matrix, matrix_from_euler_zyx
from offboard.record import COLUMNS, Record
from sim.airframe import Airframe, AirframeRates
from sim.dynamics import PlantState
from sim.inner_loop_model import InnerLoopModelParams
from sim.link_impairment import LinkImpairment


@dataclass
class RunResult:
    method: Method
    record: Record
    diverged: bool = False
    diverged_at_s: float | None = None
    divergence_reason: str = ""
    wall_time_s: float = 0.0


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
    """step(t_s, state, adaptive, dt) of the outer loop: `outer_step`, or with [compensation]
    the compensated loop (offboard.control.compensation)."""
    comp = cfg.compensation
    corridor = cfg.corridor
    if corridor is not None:  # the bounds at t (the config refuses a corridor with [compensation])
        return lambda t, st, adaptive, dt: outer_step(
            st, cfg.reference.sample(t), with_corridor(params, corridor, t), adaptive, dt
        )
    if comp is None:
        return lambda t, st, adaptive, dt: outer_step(st, cfg.reference.sample(t), params, adaptive, dt)
    g = cfg.model.gravity_m_s2
    loop = CompensatedOuterLoop(comp, 0.0, (0.0, 0.0, g))
    return lambda t, st, adaptive, dt: loop.step(t, st, cfg.reference.sample, params, adaptive, dt)


EstimateOf = Callable[[float, PlantState], TranslationalState]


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
    sim.estimate_velocity.RecordedEstimateError); the record keeps the truth."""
    if impairment is not None and not impairment.is_ideal:
        raise NotImplementedError("link impairments in the reference loop: being built (issue 10)")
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
        reason = ""
        if not airframe.is_finite():
            reason = "non-finite state"
        elif not all(far_lo[i] < s.pos_enu_m[i] < far_hi[i] for i in range(3)):
            reason = "position a whole bounds width outside the bounds"
        if not reason:
            try:
                seen = TranslationalState(s.pos_enu_m, s.vel_enu_m_s) if estimate is None else estimate(t, s)
                cmd, adaptive, diag = step(t, seen, adaptive, dt)
            except OutOfBoundsError as exc:
                reason = f"state outside the bounds' domain ({exc})"
            except NonFiniteCommandError as exc:
                reason = str(exc)
            except (ArithmeticError, ValueError) as exc:  # an overflow in the law is a divergence, not a crash
                reason = f"numerical failure in the law ({type(exc).__name__}: {exc})"
        if reason:
            result.diverged, result.diverged_at_s, result.divergence_reason = True, t, reason
            record.append(_divergence_row(t, s, ref, airframe.is_finite()))
            break
        record.append(_row(t, s, ref, cmd, airframe, adaptive, diag.tilt_limited))
        if k == n_steps:
            break
        try:
            airframe.advance(cmd, dt)
        except (ArithmeticError, ValueError) as exc:  # the same in the plant's integration
            reason = f"numerical failure in the plant ({type(exc).__name__}: {exc})"
            result.diverged, result.diverged_at_s, result.divergence_reason = True, t + dt, reason
            break
        if progress is not None and k % every == 0:
            progress(k / n_steps)
    if progress is not None:
        progress(1.0)
    result.wall_time_s = time.perf_counter() - wall0
    return result


def _lost_box(bounds: PositionBounds) -> tuple[Vec3, Vec3]:
    """PD has no barrier, so leaving the bounds is a violation, not the end; a vehicle a whole box
    width beyond them (a moving corridor's at that instant) is lost, and that counts as divergence
    for every method."""
    lo, hi = bounds.lower_m, bounds.upper_m
    far_lo = (lo[0] - (hi[0] - lo[0]), lo[1] - (hi[1] - lo[1]), lo[2] - (hi[2] - lo[2]))
    far_hi = (hi[0] + (hi[0] - lo[0]), hi[1] + (hi[1] - lo[1]), hi[2] + (hi[2] - lo[2]))
    return far_lo, far_hi


def _row(t, s: PlantState, ref, cmd, airframe: Airframe, adaptive: PositionAdaptiveState, tilt_limited: bool) -> tuple:
    """One record row (offboard.record.COLUMNS) of a step that made a command."""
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
