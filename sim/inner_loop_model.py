"""An identified autopilot inner loop, as an alternative to the paper's attitude law (pure, no I/O).

A real autopilot's attitude and rate loops, seen from SET_ATTITUDE_TARGET, are what `offboard
identify` fits (offboard/identification/fit.py): per axis of the ZYX Euler angles in NED/FRD (what ATTITUDE
reports and what the fit compares), y = gain * G(s) e^(-delay s) u with G first order
1/(tau s + 1) or second order wn^2 / (s^2 + 2 zeta wn s + wn^2); and for the thrust channel a
delay and a first-order lag. `InnerLoopModel.step` advances that model one inner period and says
what the airframe flies: the attitude (and the body rates that go with the Euler rates) and the
collective thrust. The airframe (sim.airframe) sets its attitude to it and integrates only the
translational dynamics with that thrust: the torques, the torque disturbance and the rigid body's
rotation are the autopilot's business, which is what the identified model summarises.

Thrust: the command's normalized thrust T_cmd = thrust_n / max_thrust_n (the vehicle's own
normalization, as SET_ATTITUDE_TARGET's thrust reached it) is delayed and lagged to T, and the
force is m (accel_per_norm (T - hover_thrust_norm) + g): the identified slope, and exactly the
weight at the identified hover thrust (when accel_per_norm = g / hover_thrust_norm, as `offboard
identify` writes it when the slope is not identifiable, this is m accel_per_norm T).

Yaw: a figure-eight flown at a constant heading does not identify it (the README's table), so the
table usually has no yaw keys and the schema's defaults apply: no delay, a first-order lag of
0.1 s, gain 1.

Body-rate feed-forward: the command's `rate_flu_rad_s_d` (what the personality kept of
SET_ATTITUDE_TARGET's body rates: PX4 keeps only the yaw rate when an attitude is given, ArduPilot
all three, see sim/personality_px4.py and sim/personality_ardupilot.py) is turned into Euler-angle
rates at the commanded attitude and enters each axis after the same delay as its angle, as
ArduPilot's input shaping uses it (AC_AttitudeControl::input_quaternion: the target rate is the
feed-forward plus the shaped error): first order dy/dt = (gain u - y) / tau + gain w_ff, second
order d2y/dt2 = wn^2 (gain u - y) + 2 zeta wn (gain w_ff - dy/dt). A ramp u = r t sent with its
matching rate w_ff = r is then followed with the delay only, no lag; without it, tau (or
2 zeta / wn) behind.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from offboard.control.linalg import Mat3, Vec3
from offboard.control.types import AttitudeThrustCommand
from offboard.conversions.frames import (
    R_enu_from_flu_of,
    R_ned_from_frd_of,
    euler_zyx_from_matrix,
    flu_from_frd,
    frd_from_flu,
    matrix_from_euler_zyx,
    wrap_pi,
)


@dataclass(frozen=True)
class AxisModel:
    """One axis: y = gain G(s) e^(-delay_s s) u; order 'first' (tau) or 'second' (wn, zeta)."""

    order: str = "first"
    delay_s: float = 0.0
    time_constant_s: float = 0.1
    natural_frequency_rad_s: float = 20.0
    damping: float = 0.7
    gain: float = 1.0

    @staticmethod
    def from_table(t: dict, axis: str) -> AxisModel:
        return AxisModel(
            t[f"{axis}_order"],
            t[f"{axis}_delay_s"],
            t[f"{axis}_time_constant_s"],
            t[f"{axis}_natural_frequency_rad_s"],
            t[f"{axis}_damping"],
            t[f"{axis}_gain"],
        )


@dataclass(frozen=True)
class InnerLoopModelParams:
    """The [inner_loop] table typed, with the vehicle's thrust normalization and true mass."""

    roll: AxisModel
    pitch: AxisModel
    yaw: AxisModel
    thrust_delay_s: float
    thrust_time_constant_s: float
    thrust_accel_per_norm_m_s2: float
    hover_thrust_norm: float
    max_thrust_n: float
    mass_kg: float
    gravity_m_s2: float

    @staticmethod
    def from_table(t: dict, max_thrust_n: float, mass_kg: float, gravity_m_s2: float) -> InnerLoopModelParams:
        return InnerLoopModelParams(
            AxisModel.from_table(t, "roll"),
            AxisModel.from_table(t, "pitch"),
            AxisModel.from_table(t, "yaw"),
            t["thrust_delay_s"],
            t["thrust_time_constant_s"],
            t["thrust_accel_per_norm_m_s2"],
            t["hover_thrust_norm"],
            max_thrust_n,
            mass_kg,
            gravity_m_s2,
        )


class _Channel:
    """A delay line (whole inner periods) of (command, rate feed-forward) and a first- or
    second-order lag, integrated exactly for the first order (the feed-forward held over the
    period) and with semi-implicit Euler for the second (dt << 1/wn)."""

    def __init__(self, m: AxisModel, dt: float, y0: float):
        self.m, self.dt = m, dt
        n = int(round(m.delay_s / dt))
        self.line: deque[tuple[float, float]] = deque([(y0, 0.0)] * n, maxlen=n) if n > 0 else deque()
        self.y, self.ydot = y0, 0.0
        self._a = math.exp(-dt / m.time_constant_s)

    def step(self, u: float, rate_ff: float = 0.0) -> float:
        """Advance one period with command u (rad) and its feed-forward rate (rad/s)."""
        if self.line.maxlen:
            delayed, ff = self.line[0]
            self.line.append((u, rate_ff))
        else:
            delayed, ff = u, rate_ff
        target, ff = self.m.gain * delayed, self.m.gain * ff
        if self.m.order == "second":
            wn, zeta = self.m.natural_frequency_rad_s, self.m.damping
            self.ydot += self.dt * (wn * wn * (target - self.y) + 2.0 * zeta * wn * (ff - self.ydot))
            self.y += self.dt * self.ydot
        else:
            # dy/dt = (target - y) / tau + ff: the equilibrium is target + tau ff
            settle = target + self.m.time_constant_s * ff
            y_next = settle + (self.y - settle) * self._a
            self.ydot = (y_next - self.y) / self.dt
            self.y = y_next
        return self.y


class InnerLoopModel:
    """The identified inner loop, stepped once per inner period of `dt_s` (see module docstring)."""

    def __init__(self, params: InnerLoopModelParams, dt_s: float, R0_enu_from_flu: Mat3):
        self.p, self.dt = params, dt_s
        self.reset(R0_enu_from_flu)

    def reset(self, R_enu_from_flu: Mat3, thrust_norm: float = 0.0) -> None:
        """Start at rest at this attitude (the channels hold it through their delay)."""
        roll, pitch, yaw = euler_zyx_from_matrix(R_ned_from_frd_of(R_enu_from_flu))
        self._yaw_cmd_unwrapped = yaw
        self._axes = [
            _Channel(m, self.dt, y0) for m, y0 in zip((self.p.roll, self.p.pitch, self.p.yaw), (roll, pitch, yaw))
        ]
        p = self.p
        self._thrust = _Channel(AxisModel("first", p.thrust_delay_s, p.thrust_time_constant_s), self.dt, thrust_norm)

    def step(self, cmd: AttitudeThrustCommand) -> tuple[Mat3, Vec3, float]:
        """(R_enu_from_flu, body rates FLU rad/s, collective thrust N) after one inner period."""
        roll_c, pitch_c, yaw_c = euler_zyx_from_matrix(R_ned_from_frd_of(cmd.R_enu_from_flu_d))
        # yaw is followed the short way round: unwrap the command before the lag
        self._yaw_cmd_unwrapped += wrap_pi(yaw_c - self._yaw_cmd_unwrapped)
        droll_c, dpitch_c, dyaw_c = _euler_rates(roll_c, pitch_c, frd_from_flu(cmd.rate_flu_rad_s_d))
        ch = self._axes
        roll = ch[0].step(roll_c, droll_c)
        pitch = ch[1].step(pitch_c, dpitch_c)
        yaw = ch[2].step(self._yaw_cmd_unwrapped, dyaw_c)
        R = R_enu_from_flu_of(matrix_from_euler_zyx(roll, pitch, yaw))
        rate_frd = _body_rates_frd(roll, pitch, ch[0].ydot, ch[1].ydot, ch[2].ydot)
        p = self.p
        t_norm = self._thrust.step(cmd.thrust_n / p.max_thrust_n)
        thrust_n = max(
            0.0, p.mass_kg * (p.thrust_accel_per_norm_m_s2 * (t_norm - p.hover_thrust_norm) + p.gravity_m_s2)
        )
        return R, flu_from_frd(rate_frd), thrust_n


def _euler_rates(roll: float, pitch: float, rate_frd: Vec3) -> tuple[float, float, float]:
    """ZYX Euler-angle rates of body rates (FRD) at this attitude (the inverse of
    `_body_rates_frd`); pitch is below 90 deg here (the tilt limit)."""
    p, q, r = rate_frd
    if not (p or q or r):
        return 0.0, 0.0, 0.0
    sr, cr = math.sin(roll), math.cos(roll)
    cp, tp = math.cos(pitch), math.tan(pitch)
    return p + (sr * q + cr * r) * tp, cr * q - sr * r, (sr * q + cr * r) / cp


def _body_rates_frd(roll: float, pitch: float, droll: float, dpitch: float, dyaw: float) -> Vec3:
    """Body rates of ZYX Euler angles changing at these rates."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (droll - sp * dyaw, cr * dpitch + sr * cp * dyaw, -sr * dpitch + cr * cp * dyaw)
