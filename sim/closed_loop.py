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
from offboard.control.barrier import OutOfBoundsError
from offboard.control.outer_loop import Method, NonFiniteCommandError, outer_step
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import TranslationalState
from offboard.frames import euler_zyx_from_matrix, matrix_from_euler_zyx
from offboard.record import COLUMNS, Record
from sim.airframe import Airframe, AirframeRates
from sim.dynamics import PlantState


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


def run(cfg: Config, method: Method, progress: Callable[[float], None] | None = None) -> RunResult:
    """Fly cfg's scenario with `method` for cfg.duration_s; stops early on divergence."""
    wall0 = time.perf_counter()
    params = cfg.outer_params(method)
    airframe = Airframe(
        cfg.plant, cfg.attitude, AirframeRates(cfg.rates.inner_hz, cfg.rates.plant_hz), initial_plant_state(cfg)
    )
    dt = 1.0 / cfg.rates.outer_hz
    n_steps = int(round(cfg.duration_s * cfg.rates.outer_hz))
    adaptive = PositionAdaptiveState()
    record = Record(COLUMNS)
    result = RunResult(method, record)
    every = max(1, n_steps // 50)
    # PD has no barrier, so leaving the bounds is a violation, not the end; a vehicle a whole box
    # width beyond them is lost, and that counts as divergence for every method
    lo, hi = cfg.bounds.lower_m, cfg.bounds.upper_m
    far_lo = tuple(lo[i] - (hi[i] - lo[i]) for i in range(3))
    far_hi = tuple(hi[i] + (hi[i] - lo[i]) for i in range(3))
    for k in range(n_steps + 1):
        t = k * dt
        x = airframe.x
        state = TranslationalState((x[0], x[1], x[2]), (x[3], x[4], x[5]))
        ref = cfg.reference.sample(t)
        reason = ""
        if not airframe.is_finite():
            reason = "non-finite state"
        elif not all(far_lo[i] < x[i] < far_hi[i] for i in range(3)):
            reason = "position a whole bounds width outside the bounds"
        cmd = None
        diag = None
        if not reason:
            try:
                cmd, adaptive, diag = outer_step(state, ref, params, adaptive, dt)
            except OutOfBoundsError as exc:
                reason = f"state outside the bounds' domain ({exc})"
            except NonFiniteCommandError as exc:
                reason = str(exc)
        if reason:
            result.diverged, result.diverged_at_s, result.divergence_reason = True, t, reason
            # keep the state that ended the run (it shows the violation); no command was made
            nan = math.nan
            roll, pitch, yaw = euler_zyx_from_matrix(x[6:15]) if airframe.is_finite() else (nan,) * 3
            record.append(
                (t, *x[0:6], *ref.pos_enu_m, roll, pitch, yaw, ref.yaw_enu_rad, *([nan] * (len(COLUMNS) - 14)))
            )
            break
        roll, pitch, yaw = euler_zyx_from_matrix(x[6:15])
        tau = airframe.last_torque_flu_n_m
        aa = airframe.attitude_adaptive
        record.append(
            (
                t,
                x[0],
                x[1],
                x[2],
                x[3],
                x[4],
                x[5],
                *ref.pos_enu_m,
                roll,
                pitch,
                yaw,
                ref.yaw_enu_rad,
                cmd.thrust_n,
                tau[0],
                tau[1],
                tau[2],
                *adaptive.eta_hat_m_s2,
                *adaptive.disturbance_hat_m_s2,
                *aa.eta_hat_n_m,
                *aa.torque_hat_n_m,
                float(diag.tilt_limited),
            )
        )
        if k == n_steps:
            break
        airframe.advance(cmd, dt)
        if progress is not None and k % every == 0:
            progress(k / n_steps)
    if progress is not None:
        progress(1.0)
    result.wall_time_s = time.perf_counter() - wall0
    return result
