"""A Config, a method and a link as the kernel's arrays (layout.py), and what the kernel does not
fly (`unsupported_reason`). Plain Python and numpy: importable without numba.

Every number the reference computes once per flight (tan of the tilt limit, the squared limits,
the plant's constants, exp(-dt/tau), the initial attitude, the link's arrival times) is computed
here by the reference's own code, so both engines start from the same floats."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from offboard.config.plant_params import PlantParams, SinusoidalDisturbance
from offboard.config.types import Config
from offboard.control.barrier import PositionBounds
from offboard.control.outer_loop import Method
from offboard.conversions.frames import matrix_from_euler_zyx
from offboard.kernel.pack import METHODS as _METHODS
from offboard.kernel.pack import pack_base, pack_bounds, pack_law, pack_model
from offboard.reference import trajectory as traj
from sim.closed_loop import _lost_box, identified_inner_loop
from sim.dynamics import plant_constants
from sim.kernel import layout as L
from sim.kernel.inner_pack import identified_at_rest, pack_attitude, pack_identified
from sim.link_impairment import LinkImpairment, arrival_times_s, draw

_REFERENCES = (traj.PaperTrajectory, traj.Hover, traj.Circle, traj.FigureEight)
# the Config fields the kernel reads (or knows to be irrelevant to sim.closed_loop.run); a field
# added later (a corridor, a fence, ...) that is not at its default sends the flight to the reference
_KNOWN_FIELDS = frozenset(
    ("path", "preset", "duration_s", "reference", "initial_position_enu_m", "initial_yaw_enu_rad", "bounds", "model",
     "plant", "limits", "rates", "backstepping", "pd", "attitude", "tables", "given_sections", "compensation",
     "latency", "margin_warning")  # a message about the config, not a part of the flight
)  # fmt: skip


def unsupported_reason(cfg: Config, method: Method) -> str | None:
    """Why the kernel cannot fly this flight exactly as sim.closed_loop.run does, or None."""
    if method not in _METHODS:
        return f"method {method!r} is not compiled"
    if cfg.compensation is not None:
        return "[compensation] (the compensated outer loop) is not compiled"
    if type(cfg.reference) not in _REFERENCES:
        return f"the {type(cfg.reference).__name__} reference is not compiled"
    if type(cfg.bounds) is not PositionBounds:
        return f"{type(cfg.bounds).__name__} bounds are not compiled"
    plant = cfg.plant
    if type(plant) is not PlantParams or not all(
        type(d) is SinusoidalDisturbance for d in (plant.force_disturbance_n, plant.torque_disturbance_n_m)
    ):
        return "a plant other than sim.dynamics' PlantParams is not compiled"
    for f in dataclasses.fields(cfg):
        if f.name not in _KNOWN_FIELDS and getattr(cfg, f.name) != _default(f):
            return f"config field {f.name!r} is not compiled"
    return None


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return object()  # a required field nobody knew of: never equal, so refused


def n_rows(cfg: Config) -> int:
    return int(round(cfg.duration_s * cfg.rates.outer_hz)) + 1


def pack(cfg: Config, method: Method, impairment: LinkImpairment | None) -> np.ndarray:
    """The flight's parameter vector (layout.SIZE float64)."""
    p = np.zeros(L.SIZE)
    r = cfg.rates
    dt, inner_dt = 1.0 / r.outer_hz, 1.0 / r.inner_hz
    pack_law(p, cfg.outer_params(method))
    p[L.DT], p[L.N_STEPS], p[L.INNER_DT], p[L.PLANT_DT] = dt, n_rows(cfg) - 1, inner_dt, 1.0 / r.plant_hz
    p[L.SUBSTEPS] = int(round(r.plant_hz / r.inner_hz))
    p[L.INNER_PER_OUTER] = max(1, int(round(dt / inner_dt)))
    p[L.X0 : L.X0 + 3] = cfg.initial_position_enu_m
    p[L.R0 : L.R0 + 9] = matrix_from_euler_zyx(0.0, 0.0, cfg.initial_yaw_enu_rad)
    _pack_bounds(p, cfg)
    _pack_attitude(p, cfg)
    p[L.PLANT : L.PLANT + 27] = plant_constants(cfg.plant)
    _pack_reference(p, cfg.reference)
    if impairment is not None and not impairment.is_ideal:
        p[L.IMPAIRED] = 1.0
        p[L.STALE_S], p[L.TIMEOUT_S] = impairment.stale_telemetry_s, impairment.setpoint_timeout_s
        p[L.TEL_LATENCY_S] = impairment.telemetry_latency_s
    p[L.HOVER_THRUST] = cfg.model.mass_kg * cfg.model.gravity_m_s2
    _pack_latency(p, cfg)
    return p


def _pack_latency(p: np.ndarray, cfg: Config) -> None:
    """[latency]: the worst age the flight tolerates, and the aware law's predictor (its model's
    channels as offboard.control.latency.LatencyParams.model_params computes them)."""
    lat = cfg.latency
    p[L.WORST_AGE_S] = math.inf if lat is None else lat.worst_age_s
    if lat is None or not lat.aware:
        return
    p[L.LAT_AWARE] = 1.0
    p[L.LAT_SETPOINT_DELAY] = lat.setpoint_delay_s
    pack_model(p, lat.model_params(), (0.0, 0.0, cfg.model.gravity_m_s2))
    p[L.LAT_OBSERVER_T] = lat.observer_time_constant_s


def _pack_bounds(p: np.ndarray, cfg: Config) -> None:
    pack_bounds(p, cfg.bounds)
    far_lo, far_hi = _lost_box(cfg.bounds)
    for i in range(3):
        p[L.FAR_LO + i], p[L.FAR_HI + i] = far_lo[i], far_hi[i]


def _pack_attitude(p: np.ndarray, cfg: Config) -> None:
    pack_attitude(p, cfg.attitude)


def _pack_reference(p: np.ndarray, ref) -> None:
    if not pack_base(p, L.TRAJ_KIND, L.TRAJ, ref):
        raise ValueError(f"the {type(ref).__name__} reference is not compiled")


def delay_periods(cfg: Config) -> int:
    """The longest delay line of the identified inner loop, in inner periods (0 without one)."""
    il = identified_inner_loop(cfg)
    if il is None:
        return 0
    dt = 1.0 / cfg.rates.inner_hz
    return max(int(round(d / dt)) for d in (il.roll.delay_s, il.pitch.delay_s, il.yaw.delay_s, il.thrust_delay_s))


def pack_inner_loop(p: np.ndarray, cfg: Config, ms: np.ndarray, line: np.ndarray) -> None:
    """The identified inner loop's numbers into p, its channels at rest into ms (5, 3) and line
    (4, n, 2), as sim.inner_loop_model.InnerLoopModel.reset leaves them."""
    il = identified_inner_loop(cfg)
    if il is None:
        return
    dt = 1.0 / cfg.rates.inner_hz
    R0 = matrix_from_euler_zyx(0.0, 0.0, cfg.initial_yaw_enu_rad)
    pack_identified(p, il, dt, R0)
    identified_at_rest(il, dt, R0, ms, line)


def link_draws(imp: LinkImpairment, dt_s: float, n_ticks: int) -> tuple[np.ndarray, ...]:
    """sim.link_impairment.ImpairedLink's arrival times and losses, computed by its own functions."""
    d = draw(imp, n_ticks)
    return (
        arrival_times_s(dt_s, imp.telemetry_latency_s, imp.telemetry_jitter_s, d.telemetry_jitter_u),
        d.telemetry_lost,
        arrival_times_s(dt_s, imp.setpoint_latency_s, imp.setpoint_jitter_s, d.setpoint_jitter_u),
        d.setpoint_lost,
    )
