"""The simulated airframe: the paper's plant flown by the paper's inner adaptive attitude law.

This is what sits behind the autopilot's attitude setpoint, on a real vehicle the autopilot's
attitude and rate controllers plus the physics. Both the in-process study and the MAVLink vehicle
use it: `advance(command, duration)` holds the outer loop's command (U1, R_d, rate feed-forward)
and steps the inner law every inner period and the RK4 plant every plant period.

The plant state is `x`, the integrator's flat tuple (sim.dynamics), stepped in place; the code
around the airframe reads it by name: `state` (a PlantState), `pos_enu_m`, `vel_enu_m_s`,
`R_enu_from_flu`, `rate_flu_rad_s`, `cos_tilt`.

`CompiledAirframe` is the same airframe stepped by the compiled kernel (sim.kernel.airframe: the
inner laws and the plant a batch flight flies), the same numbers bit for bit
(tests/hostile/test_vehicle_kernel.py); `make_airframe` picks one ("python" or "compiled", numba
missing: python, and why).
"""

from __future__ import annotations

from dataclasses import dataclass

from offboard.control.attitude import AttitudeAdaptiveState, AttitudeParams, attitude_law
from offboard.control.linalg import ZERO3, Mat3, Vec3
from offboard.control.types import AttitudeThrustCommand, RotationalState, TranslationalState
from sim.dynamics import (
    R22,
    R_ENU_FROM_FLU,
    PlantParams,
    PlantState,
    is_finite_state,
    pack,
    plant_constants,
    rk4_step_prepared,
    unpack,
)
from sim.inner_loop_model import InnerLoopModel, InnerLoopModelParams


@dataclass(frozen=True, slots=True)
class AirframeRates:
    """inner_hz: attitude-law rate; plant_hz: integrator rate (an integer multiple of inner_hz)."""

    inner_hz: float = 1000.0
    plant_hz: float = 1000.0

    def __post_init__(self):
        if self.inner_hz <= 0 or self.plant_hz <= 0:
            raise ValueError("rates must be positive")
        ratio = self.plant_hz / self.inner_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"plant_hz {self.plant_hz} must be an integer multiple of inner_hz {self.inner_hz}")


# re-orthonormalise R every this many plant steps (RK4's drift off SO(3) is ~1e-13 per step)
RENORMALIZE_EVERY = 10


class Airframe:
    """Mutable simulation of the plant and inner loop. Time t_s is simulated time in s."""

    def __init__(
        self,
        plant: PlantParams,
        attitude: AttitudeParams,
        rates: AirframeRates,
        initial: PlantState = PlantState(),  # noqa: B008 (frozen: one shared default is safe)
        t0_s: float = 0.0,
        inner_model: InnerLoopModelParams | None = None,
    ):
        self.plant = plant
        self.attitude = attitude
        self.rates = rates
        self.x = pack(initial)
        self.t_s = t0_s
        self.attitude_adaptive = AttitudeAdaptiveState()
        self.last_torque_flu_n_m = ZERO3
        self.last_thrust_n = 0.0
        self._inner_dt = 1.0 / rates.inner_hz
        self._plant_dt = 1.0 / rates.plant_hz
        self._substeps = int(round(rates.plant_hz / rates.inner_hz))
        self._inner_count = 0  # steps taken, so that time does not drift by float accumulation
        self._plant_count = 0
        self._t0 = t0_s
        self._plant_constants = plant_constants(plant)
        # the identified autopilot inner loop instead of the paper's law (None: the paper's law)
        self.inner_model_params = inner_model
        self.inner_model = (
            None if inner_model is None else InnerLoopModel(inner_model, self._inner_dt, initial.R_enu_from_flu)
        )

    # -- views ------------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        return unpack(self.x)

    @state.setter
    def state(self, s: PlantState) -> None:
        self.x = pack(s)
        if self.inner_model is not None:
            self.inner_model.reset(s.R_enu_from_flu)

    @property
    def pos_enu_m(self) -> Vec3:
        x = self.x
        return (x[0], x[1], x[2])

    @property
    def vel_enu_m_s(self) -> Vec3:
        x = self.x
        return (x[3], x[4], x[5])

    @property
    def R_enu_from_flu(self) -> Mat3:
        return tuple(self.x[R_ENU_FROM_FLU])

    @property
    def rate_flu_rad_s(self) -> Vec3:
        x = self.x
        return (x[15], x[16], x[17])

    @property
    def cos_tilt(self) -> float:
        """Body z projected on world up (R22): the share of the thrust that lifts."""
        return self.x[R22]

    def translational(self) -> TranslationalState:
        x = self.x
        return TranslationalState((x[0], x[1], x[2]), (x[3], x[4], x[5]))

    def is_finite(self) -> bool:
        return is_finite_state(self.x)

    # -- stepping ---------------------------------------------------------------------------
    def inner_steps_for(self, duration_s: float) -> int:
        return max(1, int(round(duration_s / self._inner_dt)))

    def advance(self, cmd: AttitudeThrustCommand, duration_s: float) -> None:
        """Hold `cmd` for duration_s (rounded to whole inner periods) of simulated time."""
        self._run(cmd, self.inner_steps_for(duration_s))

    def inner_step(self, cmd: AttitudeThrustCommand) -> None:
        """One inner period: the attitude law once, the plant for its substeps."""
        self._run(cmd, 1)

    def _run(self, cmd: AttitudeThrustCommand, n: int) -> None:
        """n inner periods holding cmd. The hot loop of every simulation: it works on locals and
        writes the airframe's attributes back once at the end."""
        if self.inner_model is not None:
            self._run_model(cmd, n)
            return
        x, adaptive = self.x, self.attitude_adaptive
        attitude, inner_dt, t0, inner_count = self.attitude, self._inner_dt, self._t0, self._inner_count
        k, dt, substeps, count = self._plant_constants, self._plant_dt, self._substeps, self._plant_count
        thrust_n = cmd.thrust_n
        t_s, tau = self.t_s, self.last_torque_flu_n_m
        for _ in range(n):
            out = attitude_law(RotationalState(x[6:15], (x[15], x[16], x[17])), cmd, attitude, adaptive, inner_dt)
            adaptive = out.adaptive
            tau = out.torque_flu_n_m
            u = (thrust_n, tau[0], tau[1], tau[2])
            t = t_s
            for _ in range(substeps):
                count += 1
                x = rk4_step_prepared(t, x, u, dt, k, count % RENORMALIZE_EVERY == 0)
                t += dt
            inner_count += 1
            t_s = t0 + inner_count * inner_dt  # counted, so that time does not drift by accumulation
        self.x, self.attitude_adaptive, self.t_s = x, adaptive, t_s
        self._inner_count, self._plant_count = inner_count, count
        self.last_torque_flu_n_m, self.last_thrust_n = tau, thrust_n

    def _run_model(self, cmd: AttitudeThrustCommand, n: int) -> None:
        """n inner periods through the identified inner loop (sim.inner_loop_model): each period
        the model sets the attitude and body rates, and the plant integrates the translation under
        the model's thrust with no torque (the autopilot's loop is inside the model)."""
        x, model, inner_dt, t0, inner_count = self.x, self.inner_model, self._inner_dt, self._t0, self._inner_count
        assert model is not None
        k, dt, substeps, count = self._plant_constants, self._plant_dt, self._substeps, self._plant_count
        t_s, thrust_n = self.t_s, self.last_thrust_n
        for _ in range(n):
            R, rate, thrust_n = model.step(cmd)
            x = (*x[0:6], *R, *rate)
            u = (thrust_n, 0.0, 0.0, 0.0)
            t = t_s
            for _ in range(substeps):
                count += 1
                x = rk4_step_prepared(t, x, u, dt, k, count % RENORMALIZE_EVERY == 0)
                t += dt
            inner_count += 1
            t_s = t0 + inner_count * inner_dt
        self.x, self.t_s = x, t_s
        self._inner_count, self._plant_count = inner_count, count
        self.last_torque_flu_n_m, self.last_thrust_n = ZERO3, thrust_n


AIRFRAMES = ("compiled", "python")  # what `make_airframe` builds: the kernel's, the readable reference


class _AfSlot:
    """One number of CompiledAirframe's af array as an attribute (the index is sim.kernel.flight's
    AF_* slot; written out here so that this module imports no numba)."""

    def __init__(self, index: int, kind: type = float):
        self.index, self.kind = index, kind

    def __get__(self, obj, owner=None):
        return self if obj is None else self.kind(obj._af[self.index])

    def __set__(self, obj, value) -> None:
        obj._af[self.index] = value


class CompiledAirframe(Airframe):
    """The Airframe stepped by the compiled kernel (sim.kernel.airframe.airframe_periods). Its
    state lives in the kernel's arrays; `x` is their tuple, refreshed after each call, and what is
    assigned to `x` (ground contact, `state`) is written back. `inner_model` is None here (the
    identified loop's state is in the kernel's arrays); `inner_model_params` says which law flies."""

    def __init__(
        self,
        plant: PlantParams,
        attitude: AttitudeParams,
        rates: AirframeRates,
        initial: PlantState = PlantState(),  # noqa: B008 (frozen: one shared default is safe)
        t0_s: float = 0.0,
        inner_model: InnerLoopModelParams | None = None,
    ):
        import numpy as np

        from sim.kernel import layout as L
        from sim.kernel.airframe import airframe_periods, warm_up
        from sim.kernel.flight import AF_INNER, AF_PLANT, AF_SIZE, AF_T, AF_T0, AF_TAU, AF_THRUST
        from sim.kernel.inner import CMD_SIZE
        from sim.kernel.inner_pack import identified_delay_periods, pack_attitude, pack_identified

        slots = (type(self).t_s, type(self)._inner_count, type(self)._plant_count, type(self).last_thrust_n)
        assert [a.index for a in slots] == [AF_T, AF_INNER, AF_PLANT, AF_THRUST] and AF_TAU == 3, "the af slots"
        warm_up()
        inner_dt = 1.0 / rates.inner_hz
        p = np.zeros(L.SIZE)
        p[L.INNER_DT], p[L.PLANT_DT] = inner_dt, 1.0 / rates.plant_hz
        p[L.SUBSTEPS] = int(round(rates.plant_hz / rates.inner_hz))
        pack_attitude(p, attitude)
        p[L.PLANT : L.PLANT + 27] = plant_constants(plant)
        delay = 0
        if inner_model is not None:
            pack_identified(p, inner_model, inner_dt, initial.R_enu_from_flu)
            delay = identified_delay_periods(inner_model, inner_dt)
        self._p = p
        self._xa, self._cmd, self._att, self._af = np.zeros(18), np.zeros(CMD_SIZE), np.zeros(6), np.zeros(AF_SIZE)
        self._ms, self._line = np.zeros((5, 3)), np.zeros((4, max(delay, 1), 2))
        self._kernel = airframe_periods
        self._xt: tuple = ()
        self._af[AF_T0] = t0_s
        super().__init__(plant, attitude, rates, PlantState(), t0_s, None)
        self.inner_model_params = inner_model
        self.state = initial  # and the identified loop's channels at rest at its attitude

    # -- the kernel's arrays as the Airframe's attributes -------------------------------------
    @property
    def x(self) -> tuple:
        return self._xt

    @x.setter
    def x(self, value) -> None:
        self._xa[:] = value
        self._xt = tuple(self._xa.tolist())

    @property
    def state(self) -> PlantState:
        return unpack(self._xt)

    @state.setter
    def state(self, s: PlantState) -> None:
        self.x = pack(s)
        il = self.inner_model_params
        if il is not None:
            from sim.kernel.inner_pack import identified_at_rest

            identified_at_rest(il, self._inner_dt, s.R_enu_from_flu, self._ms, self._line)

    # the airframe's clock, counters and last inputs, in the kernel's af array (sim.kernel.flight.AF_*)
    t_s = _AfSlot(0)  # AF_T
    _inner_count = _AfSlot(1, int)  # AF_INNER
    _plant_count = _AfSlot(2, int)  # AF_PLANT
    last_thrust_n = _AfSlot(7)  # AF_THRUST

    @property
    def last_torque_flu_n_m(self) -> Vec3:
        a = self._af
        return (float(a[3]), float(a[4]), float(a[5]))  # AF_TAU ..

    @last_torque_flu_n_m.setter
    def last_torque_flu_n_m(self, value: Vec3) -> None:
        self._af[3:6] = value

    @property
    def attitude_adaptive(self) -> AttitudeAdaptiveState:
        a = self._att.tolist()
        return AttitudeAdaptiveState((a[0], a[1], a[2]), (a[3], a[4], a[5]))

    @attitude_adaptive.setter
    def attitude_adaptive(self, value: AttitudeAdaptiveState) -> None:
        self._att[:] = (*value.eta_hat_n_m, *value.torque_hat_n_m)

    # -- stepping -------------------------------------------------------------------------------
    def _run(self, cmd: AttitudeThrustCommand, n: int) -> None:
        """n inner periods holding cmd, in one compiled call."""
        c = self._cmd
        c[:] = (cmd.thrust_n, *cmd.R_enu_from_flu_d, *cmd.rate_flu_rad_s_d, *cmd.rate_dot_flu_rad_s2_d)
        self._kernel(self._p, self._xa, c, self._att, self._af, self._ms, self._line, n)
        self._xt = tuple(self._xa.tolist())


def compiled_unavailable() -> str:
    """Why the compiled airframe cannot run here ("" when it can): numba not importable (the
    runner's law's check, offboard.kernel.law.available)."""
    from offboard.kernel.law import available

    return available()[1]


def make_airframe(
    kind: str,
    plant: PlantParams,
    attitude: AttitudeParams,
    rates: AirframeRates,
    initial: PlantState = PlantState(),  # noqa: B008 (frozen: one shared default is safe)
    t0_s: float = 0.0,
    inner_model: InnerLoopModelParams | None = None,
) -> Airframe:
    """The airframe of `kind` (AIRFRAMES): "compiled" (the kernel) or "python" (the reference)."""
    if kind == "compiled":
        return CompiledAirframe(plant, attitude, rates, initial, t0_s, inner_model)
    if kind == "python":
        return Airframe(plant, attitude, rates, initial, t0_s, inner_model)
    raise ValueError(f"unknown airframe {kind!r} (compiled or python)")
