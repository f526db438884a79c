"""A Config, a method and a link as the kernel's arrays (layout.py), and what the kernel does not
fly (`unsupported_reason`). Plain Python and numpy: importable without numba.

Every number the reference computes once per flight (tan of the tilt limit, the squared limits,
the plant's constants, exp(-dt/tau), the initial attitude, the link's arrival times) is computed
here by the reference's own code, so both engines start from the same floats."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from offboard import trajectory as traj
from offboard.config import Config
from offboard.control.barrier import BarrierForm, PositionBounds
from offboard.control.outer_loop import Method
from offboard.control.types import RobustForm
from offboard.frames import matrix_from_euler_zyx
from offboard.plant_params import PlantParams, SinusoidalDisturbance
from sim.closed_loop import _lost_box, identified_inner_loop
from sim.dynamics import plant_constants
from sim.kernel import layout as L
from sim.kernel.inner_pack import identified_at_rest, pack_attitude, pack_identified
from sim.link_impairment import LinkImpairment, arrival_times_s, draw

_METHODS = {Method.ADAPTIVE: L.METHOD_ADAPTIVE, Method.NON_ADAPTIVE: L.METHOD_NON_ADAPTIVE, Method.PD: L.METHOD_PD}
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
    p[L.METHOD] = _METHODS[method]
    p[L.DT], p[L.N_STEPS], p[L.INNER_DT], p[L.PLANT_DT] = dt, n_rows(cfg) - 1, inner_dt, 1.0 / r.plant_hz
    p[L.SUBSTEPS] = int(round(r.plant_hz / r.inner_hz))
    p[L.INNER_PER_OUTER] = max(1, int(round(dt / inner_dt)))
    p[L.X0 : L.X0 + 3] = cfg.initial_position_enu_m
    p[L.R0 : L.R0 + 9] = matrix_from_euler_zyx(0.0, 0.0, cfg.initial_yaw_enu_rad)
    _pack_bounds(p, cfg)
    _pack_outer(p, cfg)
    _pack_attitude(p, cfg)
    p[L.PLANT : L.PLANT + 27] = plant_constants(cfg.plant)
    _pack_reference(p, cfg.reference)
    if impairment is not None and not impairment.is_ideal:
        p[L.IMPAIRED] = 1.0
        p[L.STALE_S], p[L.TIMEOUT_S] = impairment.stale_telemetry_s, impairment.setpoint_timeout_s
        p[L.TEL_LATENCY_S] = impairment.telemetry_latency_s
    p[L.HOVER_THRUST] = cfg.model.mass_kg * cfg.model.gravity_m_s2
    p[L.TWO] = 2.0
    _pack_latency(p, cfg)
    return p


def _pack_latency(p: np.ndarray, cfg: Config) -> None:
    """[latency]: the worst age the flight tolerates, and the aware law's predictor (its model's
    channels as offboard.control.latency.LatencyParams.model_params computes them)."""
    lat = cfg.latency
    p[L.WORST_AGE_S] = math.inf if lat is None else lat.worst_age_s
    if lat is None or not lat.aware:
        return
    model = lat.model_params()
    p[L.LAT_AWARE] = 1.0
    p[L.LAT_SETPOINT_DELAY] = lat.setpoint_delay_s
    for i in range(3):
        ch = model.channel(i)
        p[L.LAT_DELAY + i], p[L.LAT_TAU + i] = ch.delay_s, ch.time_constant_s
    p[L.LAT_LONGEST_DELAY] = model.longest_delay_s
    p[L.LAT_MAX_SUBSTEP] = model.max_substep_s
    p[L.LAT_OBSERVER_T] = lat.observer_time_constant_s
    p[L.LAT_HOVER : L.LAT_HOVER + 3] = (0.0, 0.0, cfg.model.gravity_m_s2)


def _pack_bounds(p: np.ndarray, cfg: Config) -> None:
    axes = cfg.bounds.axes()
    p[L.BARRIER_PAPER] = cfg.bounds.form is BarrierForm.PAPER
    far_lo, far_hi = _lost_box(cfg.bounds)
    for i, a in enumerate(axes):
        p[L.LO + i], p[L.UP + i], p[L.CENTER + i], p[L.HALF_W + i] = a.lower, a.upper, a.center, a.half_width
        p[L.FAR_LO + i], p[L.FAR_HI + i] = far_lo[i], far_hi[i]


def _pack_outer(p: np.ndarray, cfg: Config) -> None:
    m, bs, lim = cfg.model, cfg.backstepping, cfg.limits
    p[L.MODEL_MASS], p[L.MODEL_G] = m.mass_kg, m.gravity_m_s2
    p[L.MODEL_DRAG : L.MODEL_DRAG + 3] = m.drag_kg_s
    p[L.K1 : L.K1 + 3], p[L.K2 : L.K2 + 3] = bs.k1, bs.k2
    p[L.LAMBDA], p[L.SIGMA], p[L.ROBUST_NORM] = bs.adapt_lambda, bs.adapt_sigma, bs.robust_form is RobustForm.NORM
    p[L.DGAIN : L.DGAIN + 3] = bs.disturbance_gain
    p[L.DMAX], p[L.TGAIN] = bs.disturbance_max_m_s2, bs.thrust_gain
    p[L.TS_MIN], p[L.TS_MAX], p[L.CROSS_W] = bs.thrust_scale_min, bs.thrust_scale_max, bs.cross_weight
    p[L.KP : L.KP + 3], p[L.KD : L.KD + 3] = cfg.pd.kp, cfg.pd.kd
    p[L.TAN_TILT] = math.tan(lim.max_tilt_rad)
    p[L.THRUST_MIN], p[L.THRUST_MAX], p[L.THRUST_MAX_SQ] = lim.thrust_min_n, lim.thrust_max_n, lim.thrust_max_n**2


def _pack_attitude(p: np.ndarray, cfg: Config) -> None:
    pack_attitude(p, cfg.attitude)


def _pack_reference(p: np.ndarray, ref) -> None:
    t = L.TRAJ
    values: tuple[float, ...]
    if isinstance(ref, traj.PaperTrajectory):
        p[L.TRAJ_KIND] = L.TRAJ_PAPER
        values = (ref.amplitude_x_m, ref.amplitude_y_m, ref.omega_rad_s, ref.amplitude_z_m, ref.rate_z_1_s,
                  ref.yaw_amplitude_rad, ref.yaw_omega_rad_s)  # fmt: skip
    elif isinstance(ref, traj.Hover):
        p[L.TRAJ_KIND] = L.TRAJ_HOVER
        values = (*ref.pos_enu_m, ref.yaw_enu_rad)
    elif isinstance(ref, traj.Circle):
        p[L.TRAJ_KIND] = L.TRAJ_CIRCLE
        values = (*ref.center_enu_m, ref.radius_m, ref.omega_rad_s, ref.yaw_enu_rad, float(ref.yaw_follows))
    else:
        p[L.TRAJ_KIND] = L.TRAJ_FIGURE_EIGHT
        values = (*ref.center_enu_m, ref.half_length_m, ref.half_width_m, ref.omega_rad_s, ref.yaw_enu_rad)
    p[t : t + len(values)] = values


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
