"""The inner loops' numbers in a flight's parameter vector (layout.py): the paper's attitude law
and the identified inner loop with its channels at rest. Plain Python and numpy, importable
without numba; pack.py (a batch flight) and sim.airframe.CompiledAirframe (the vehicle) both
use them."""

from __future__ import annotations

import math

import numpy as np

from offboard.control.attitude import AttitudeErrorForm, AttitudeParams
from offboard.control.types import RobustForm
from offboard.conversions.frames import R_ned_from_frd_of, euler_zyx_from_matrix
from sim.inner_loop_model import AxisModel, InnerLoopModelParams
from sim.kernel import layout as L


def pack_attitude(p: np.ndarray, a: AttitudeParams) -> None:
    """The paper's inner law's numbers (offboard.control.attitude.AttitudeParams) into p."""
    p[L.J_NOM : L.J_NOM + 3], p[L.K3 : L.K3 + 3], p[L.K4 : L.K4 + 3] = a.inertia_kg_m2, a.k3, a.k4
    p[L.A_LAMBDA], p[L.A_SIGMA] = a.adapt_lambda, a.adapt_sigma
    p[L.ATT_SQRT] = a.error_form is AttitudeErrorForm.SQRT
    p[L.ATT_ROBUST_NORM] = a.robust_form is RobustForm.NORM
    p[L.A_DGAIN : L.A_DGAIN + 3] = a.disturbance_gain
    p[L.A_DCROSS], p[L.A_DMAX] = a.disturbance_cross, a.disturbance_max_n_m
    p[L.A_FREEZE_SQ] = a.disturbance_freeze_error**2


def _channels(il: InnerLoopModelParams) -> tuple[AxisModel, ...]:
    """roll, pitch, yaw and the thrust channel, as sim.inner_loop_model.InnerLoopModel.reset builds them."""
    return il.roll, il.pitch, il.yaw, AxisModel("first", il.thrust_delay_s, il.thrust_time_constant_s)


def identified_delay_periods(il: InnerLoopModelParams, dt: float) -> int:
    """The longest delay line of the identified loop stepped every dt s, in inner periods."""
    return max(int(round(m.delay_s / dt)) for m in _channels(il))


def pack_identified(p: np.ndarray, il: InnerLoopModelParams, dt: float, R0) -> None:
    """The identified inner loop (stepped every dt s, starting at attitude R0) into p."""
    p[L.INNER_MODEL] = 1.0
    y0s = euler_zyx_from_matrix(R_ned_from_frd_of(R0))
    for j, (m, y0) in enumerate(zip(_channels(il), (*y0s, 0.0))):
        n = int(round(m.delay_s / dt))
        if j < 3:
            b = L.AXES + j * L.AXIS_SIZE
            p[b : b + L.AXIS_SIZE] = (m.order == "second", n, m.time_constant_s, math.exp(-dt / m.time_constant_s),
                                      m.natural_frequency_rad_s, m.damping, m.gain, y0)  # fmt: skip
        else:
            p[L.THR_DELAY_N], p[L.THR_TAU], p[L.THR_A] = n, m.time_constant_s, math.exp(-dt / m.time_constant_s)
    p[L.IL_MAX_THRUST], p[L.IL_MASS] = il.max_thrust_n, il.mass_kg
    p[L.IL_ACCEL_PER_NORM], p[L.IL_HOVER] = il.thrust_accel_per_norm_m_s2, il.hover_thrust_norm
    p[L.IL_G] = il.gravity_m_s2


def identified_at_rest(il: InnerLoopModelParams, dt: float, R, ms: np.ndarray, line: np.ndarray) -> None:
    """The channels at rest at attitude R with no thrust, into ms (5, 3) and line (4, n, 2):
    sim.inner_loop_model.InnerLoopModel.reset(R)."""
    ms[:] = 0.0
    line[:] = 0.0
    y0s = euler_zyx_from_matrix(R_ned_from_frd_of(R))
    for j, (m, y0) in enumerate(zip(_channels(il), (*y0s, 0.0))):
        ms[j, 0] = y0
        line[j, : int(round(m.delay_s / dt)), 0] = y0
    ms[4, 0] = y0s[2]
