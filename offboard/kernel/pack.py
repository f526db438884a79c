"""The outer law's parameters as the compiled law's vector (layout.py): OuterParams, and the
predictor's model of [compensation] or [latency] aware. Plain Python and numpy: importable
without numba. Every number the reference computes once (tan of the tilt limit, the squared
limit, a barrier's centre and half width, the model's channels) is computed by the reference's
own code or with its own expression, so both engines start from the same floats."""

from __future__ import annotations

import math

import numpy as np

from offboard.control.barrier import BarrierForm, PositionBounds
from offboard.control.compensation import CompensationParams
from offboard.control.outer_loop import Method, OuterParams
from offboard.control.types import RobustForm
from offboard.kernel import layout as L
from offboard.reference import trajectory as traj

METHODS = {Method.ADAPTIVE: L.METHOD_ADAPTIVE, Method.NON_ADAPTIVE: L.METHOD_NON_ADAPTIVE, Method.PD: L.METHOD_PD}


def pack_bounds(p: np.ndarray, bounds: PositionBounds) -> None:
    """The bounds at this instant (a moving corridor's walls with their rates and accelerations)."""
    p[L.BARRIER_PAPER] = bounds.form is BarrierForm.PAPER
    for i, a in enumerate(bounds.axes()):
        p[L.LO + i], p[L.UP + i], p[L.CENTER + i], p[L.HALF_W + i] = a.lower, a.upper, a.center, a.half_width
        p[L.LO_RATE + i], p[L.UP_RATE + i] = a.lower_rate, a.upper_rate
        p[L.LO_ACC + i], p[L.UP_ACC + i] = a.lower_acc, a.upper_acc


def pack_law(p: np.ndarray, params: OuterParams) -> None:
    """The method, the nominal model, the gains and the limits (the bounds: pack_bounds)."""
    m, bs, lim = params.model, params.backstepping, params.limits
    p[L.METHOD] = METHODS[params.method]
    p[L.MODEL_MASS], p[L.MODEL_G] = m.mass_kg, m.gravity_m_s2
    p[L.MODEL_DRAG : L.MODEL_DRAG + 3] = m.drag_kg_s
    p[L.K1 : L.K1 + 3], p[L.K2 : L.K2 + 3] = bs.k1, bs.k2
    p[L.LAMBDA], p[L.SIGMA], p[L.ROBUST_NORM] = bs.adapt_lambda, bs.adapt_sigma, bs.robust_form is RobustForm.NORM
    p[L.DGAIN : L.DGAIN + 3] = bs.disturbance_gain
    p[L.DMAX], p[L.TGAIN] = bs.disturbance_max_m_s2, bs.thrust_gain
    p[L.TS_MIN], p[L.TS_MAX], p[L.CROSS_W] = bs.thrust_scale_min, bs.thrust_scale_max, bs.cross_weight
    p[L.KP : L.KP + 3], p[L.KD : L.KD + 3] = params.pd.kp, params.pd.kd
    p[L.TAN_TILT] = math.tan(lim.max_tilt_rad)
    p[L.THRUST_MIN], p[L.THRUST_MAX], p[L.THRUST_MAX_SQ] = lim.thrust_min_n, lim.thrust_max_n, lim.thrust_max_n**2
    p[L.TWO], p[L.THREE] = 2.0, 3.0


def pack_model(p: np.ndarray, model: CompensationParams, hover_accel_enu_m_s2: tuple[float, float, float]) -> None:
    """A predictor's autopilot model (AutopilotModel's parameters) and its steady hover."""
    for i in range(3):
        ch = model.channel(i)
        p[L.LAT_DELAY + i], p[L.LAT_TAU + i] = ch.delay_s, ch.time_constant_s
    p[L.LAT_LONGEST_DELAY] = model.longest_delay_s
    p[L.LAT_MAX_SUBSTEP] = model.max_substep_s
    p[L.LAT_HOVER : L.LAT_HOVER + 3] = hover_accel_enu_m_s2


def pack_compensation(p: np.ndarray, c: CompensationParams, hover_accel_enu_m_s2: tuple[float, float, float]) -> None:
    """[compensation]: its model, observer, velocity filter, lag inversion and rate feed-forward."""
    pack_model(p, c, hover_accel_enu_m_s2)
    p[L.LAT_OBSERVER_T] = c.observer_time_constant_s
    p[L.COMP_PREDICT], p[L.COMP_INVERT_LAG], p[L.COMP_RATE_FF] = c.predict_delay, c.invert_lag, c.rate_feedforward
    p[L.COMP_LAG_GAIN], p[L.COMP_CROSSOVER], p[L.COMP_H] = c.lag_gain, c.velocity_crossover_s, c.derivative_step_s


def pack_base(p: np.ndarray, kind_slot: int, j: int, ref) -> bool:
    """A paper, hover, circle or figure-eight reference as trajectory.base reads it (False for
    any other kind: nothing packed)."""
    values: tuple[float, ...]
    if type(ref) is traj.PaperTrajectory:
        kind = L.TRAJ_PAPER
        values = (ref.amplitude_x_m, ref.amplitude_y_m, ref.omega_rad_s, ref.amplitude_z_m, ref.rate_z_1_s,
                  ref.yaw_amplitude_rad, ref.yaw_omega_rad_s)  # fmt: skip
    elif type(ref) is traj.Hover:
        kind, values = L.TRAJ_HOVER, (*ref.pos_enu_m, ref.yaw_enu_rad)
    elif type(ref) is traj.Circle:
        kind = L.TRAJ_CIRCLE
        values = (*ref.center_enu_m, ref.radius_m, ref.omega_rad_s, ref.yaw_enu_rad, float(ref.yaw_follows))
    elif type(ref) is traj.FigureEight:
        kind = L.TRAJ_FIGURE_EIGHT
        values = (*ref.center_enu_m, ref.half_length_m, ref.half_width_m, ref.omega_rad_s, ref.yaw_enu_rad)
    else:
        return False
    p[kind_slot] = kind
    p[j : j + len(values)] = values
    return True


def _pack_part(p: np.ndarray, k: int, ref) -> bool:
    """trajectory.reference_at's one side: a base reference, or Shifted of one."""
    if type(ref) is traj.Shifted:
        p[k + 1], p[k + 2 : k + 5], p[k + 5] = 1.0, ref.offset_enu_m, ref.t0_s
        return pack_base(p, k, k + 6, ref.inner)
    p[k + 1] = 0.0
    return pack_base(p, k, k + 6, ref)


def pack_reference(p: np.ndarray, reference, t0_s: float, yaw_offset_rad: float) -> bool:
    """The runner's phase reference (reference.sample(t - t0_s), its yaw + yaw_offset_rad) for
    trajectory.reference_at; False (REF_ON 0: the caller samples it) for one it cannot sample."""
    ok = False
    if type(reference) is traj.Blend:
        p[L.REF_BLEND], p[L.REF_BLEND_T0], p[L.REF_BLEND_DURATION] = 1.0, reference.t0_s, reference.duration_s
        ok = _pack_part(p, L.REF_A, reference.first) and _pack_part(p, L.REF_B, reference.second)
    else:
        p[L.REF_BLEND] = 0.0
        ok = _pack_part(p, L.REF_A, reference)
    p[L.REF_ON], p[L.REF_T0], p[L.REF_YAW_OFFSET] = ok, t0_s, yaw_offset_rad
    return ok
