"""The compiled outer law as the runner calls it: the same interfaces as the readable reference
(offboard.control.outer_loop.outer_step, compensation.CompensatedOuterLoop,
latency.LatencyAwareOuterLoop), the same values and the same exceptions, computed by the numba
kernel of this package. Importable without numba (`available()` says whether it runs);
`warm_up()` compiles it, or loads it from numba's on-disk cache, once per process."""

from __future__ import annotations

import math
import sys
import threading
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from offboard.control.barrier import OutOfBoundsError
from offboard.control.compensation import CompensationParams, Prediction, ReferenceAt
from offboard.control.latency import LatencyParams
from offboard.control.linalg import Vec3
from offboard.control.outer_loop import NonFiniteCommandError, OuterDiagnostics, OuterParams
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import AttitudeThrustCommand, ReferenceSample, TranslationalState
from offboard.kernel import layout as L
from offboard.kernel.pack import pack_bounds, pack_compensation, pack_law, pack_model, pack_reference

if TYPE_CHECKING:  # (offboard.link.setpoint imports pymavlink: only where the setpoint is made)
    from offboard.conversions.thrust_model import ThrustModel
    from offboard.link.setpoint import AttitudeSetpoint, ThrustRange

# what steps.py's memory vector holds where (steps.py itself imports numba)
_M_AD, _M_CMD, _M_WORK, _M_DETAIL, _M_PRED, _M_STP, _M_WORK2 = 0, 7, 23, 47, 51, 60, 66
_M_OUT = 106  # everything the wrappers read lies before this
_M_ST = 148
_M_SIZE = 188
_ST_OLDER, _ST_HORIZON, _ST_B, _ST_S_HAT = 14, 15, 8, 11
_WORK_LIMITED, _WORK_TILT, _WORK_THRUST_LIMITED, _WORK_EPS2, _WORK_EPS1 = 19, 22, 23, 9, 13
_WORK2_ACCEL = 37
_CMDS_ROWS = 1024  # the model's window (compacted when full): ~ (longest delay + 1 s) of commands
_ANCHOR_ROWS, _ANCHOR_SIZE = 4096, 10


_NO_REF = (0.0,) * 12  # (the kernel samples the reference itself)
_NO_REFS = (0.0,) * 36


def available() -> tuple[bool, str]:
    """(numba importable, why not)."""
    try:
        import numba  # noqa: F401
    except ImportError as exc:
        return False, f"numba is not importable ({exc})"
    return True, ""


def _steps():
    from offboard.kernel import steps

    assert (steps.M_SIZE, steps.M_ST, steps.M_SEEN) == (_M_SIZE, _M_ST, _M_OUT), "law.py's copy of steps.py's layout"
    return steps


def flat(r: ReferenceSample) -> tuple[float, ...]:
    """A reference sample as the kernel's 12 numbers."""
    p, v, a = r.pos_enu_m, r.vel_enu_m_s, r.acc_enu_m_s2
    return (p[0], p[1], p[2], v[0], v[1], v[2], a[0], a[1], a[2], r.yaw_enu_rad, r.yaw_rate_rad_s, r.yaw_acc_rad_s2)


def _flat_mixed(reference_at: ReferenceAt, t0: float, t1: float, t2: float) -> tuple[float, ...]:
    """compensation._mixed_reference as the kernel's 12 numbers (axis i at t_i; yaw at x's time)."""
    rx = reference_at(t0)
    ry = rx if t1 == t0 else reference_at(t1)
    rz = rx if t2 == t0 else reference_at(t2)
    px, vx, ax = rx.pos_enu_m, rx.vel_enu_m_s, rx.acc_enu_m_s2
    py, vy, ay = ry.pos_enu_m, ry.vel_enu_m_s, ry.acc_enu_m_s2
    pz, vz, az = rz.pos_enu_m, rz.vel_enu_m_s, rz.acc_enu_m_s2
    return (px[0], py[1], pz[2], vx[0], vy[1], vz[2], ax[0], ay[1], az[2],
            rx.yaw_enu_rad, rx.yaw_rate_rad_s, rx.yaw_acc_rad_s2)  # fmt: skip


def _seen(state: TranslationalState) -> tuple[float, ...]:
    p, v = state.pos_enu_m, state.vel_enu_m_s
    return (p[0], p[1], p[2], v[0], v[1], v[2])


def _ad(a: PositionAdaptiveState) -> tuple[float, ...]:
    e, d = a.eta_hat_m_s2, a.disturbance_hat_m_s2
    return (e[0], e[1], e[2], d[0], d[1], d[2], a.thrust_scale_hat)


class _Law:
    """The parameter vector p (packed again only for what changed: a moving corridor's bounds
    every cycle, the rest when the phase's parameters change) and the memory vector m."""

    def __init__(self) -> None:
        self.p = np.zeros(L.LAW_SIZE)
        self.m = np.zeros(_M_SIZE)
        self._params: OuterParams | None = None
        self._bounds: Any = None
        self._law: tuple = ()
        self._reference: tuple | None = None

    def use(self, params: OuterParams) -> None:
        if params is self._params:
            return
        if params.bounds is not self._bounds:
            pack_bounds(self.p, params.bounds)
            self._bounds = params.bounds
        law = (params.method, params.model, params.backstepping, params.pd, params.limits)
        if len(self._law) != len(law) or any(a is not b for a, b in zip(law, self._law)):
            pack_law(self.p, params)
            self._law = law
        self._params = params

    def sample_in_kernel(self, reference_at: ReferenceAt) -> bool:
        """Whether the kernel samples reference_at itself (trajectory.reference_at): a phase
        reference (offboard.runner.flight.PhaseReference: reference, t0_s, yaw_offset_rad) or a
        reference's own bound `sample`, of a kind it compiles; else the wrapper samples it."""
        source = getattr(reference_at, "reference", None)
        if source is not None:
            key = (source, float(reference_at.t0_s), float(reference_at.yaw_offset_rad))  # type: ignore[attr-defined]
        elif getattr(reference_at, "__name__", "") == "sample" and hasattr(reference_at, "__self__"):
            key = (reference_at.__self__, 0.0, 0.0)
        else:
            key = None
        if key is None:
            self.p[L.REF_ON], self._reference = 0.0, None
            return False
        r = self._reference
        if r is None or r[0] is not key[0] or r[1:] != key[1:]:
            pack_reference(self.p, *key)
            self._reference = key
        return self.p[L.REF_ON] != 0.0

    def fail(self, code: int, params: OuterParams) -> None:
        """The reference's exception for a failed step."""
        d = self.m[_M_DETAIL : _M_DETAIL + 4].tolist()
        if code == L.END_OUT_OF_BOUNDS:
            axis = int(d[0])
            b = params.bounds.axes()[axis]
            raise OutOfBoundsError(axis, d[1], b.lower, b.upper)
        if code == L.END_NON_FINITE_COMMAND:
            raise NonFiniteCommandError(f"outer loop produced a non-finite command from force {(d[0], d[1], d[2])}")
        if code == L.END_NORMALIZE:
            raise ValueError("cannot normalize a zero or non-finite vector")
        if code == L.END_OVERFLOW:
            raise OverflowError(34, "Numerical result out of range")
        raise AssertionError(f"unknown end code {code}")

    def result(self, accel_at: int) -> tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics, list]:
        """The step's command, adaptive state and diagnostics (accel_at: where its acceleration is)."""
        v = self.m[:_M_OUT].tolist()
        c, w = _M_CMD, _M_WORK
        cmd = AttitudeThrustCommand(
            v[c],
            tuple(v[c + 1 : c + 10]),
            (v[c + 10], v[c + 11], v[c + 12]),
            (v[c + 13], v[c + 14], v[c + 15]),
        )
        adaptive = PositionAdaptiveState((v[0], v[1], v[2]), (v[3], v[4], v[5]), v[6])
        a, f, e1, e2 = accel_at, w + _WORK_LIMITED, w + _WORK_EPS1, w + _WORK_EPS2
        diag = OuterDiagnostics(
            (v[a], v[a + 1], v[a + 2]),
            (v[f], v[f + 1], v[f + 2]),
            v[w + _WORK_TILT] != 0.0,
            v[w + _WORK_THRUST_LIMITED] != 0.0,
            (v[e1], v[e1 + 1], v[e1 + 2]),
            (v[e2], v[e2 + 1], v[e2 + 2]),
        )
        return cmd, adaptive, diag, v

    @staticmethod
    def prediction(v: list) -> Prediction:
        k = _M_PRED
        return Prediction((v[k], v[k + 1], v[k + 2]), (v[k + 3], v[k + 4], v[k + 5]), (v[k + 6], v[k + 7], v[k + 8]))


class CompiledOuterStep:
    """offboard.control.outer_loop.outer_step, compiled: a StepFn."""

    def __init__(self) -> None:
        self._steps = _steps()
        self._law = _Law()

    def __call__(
        self,
        state: TranslationalState,
        ref: ReferenceSample,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
    ) -> tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics]:
        law = self._law
        law.use(params)
        code = self._steps.plain_step(law.p, law.m, _seen(state), flat(ref), _ad(adaptive), float(dt_s))
        if code != L.END_NONE:
            law.fail(code, params)
        cmd, adaptive, diag, _ = law.result(_M_WORK)
        return cmd, adaptive, diag


class CompiledCompensatedLoop:
    """offboard.control.compensation.CompensatedOuterLoop, compiled (the same interface)."""

    def __init__(self, params: CompensationParams, t_s: float = 0.0, hover_accel_enu_m_s2: Vec3 = (0.0, 0.0, 9.80665)):
        self.p = params
        self._steps = _steps()
        self._law = _Law()
        self._cmds = np.zeros((_CMDS_ROWS, 4))
        self.reset(t_s, hover_accel_enu_m_s2)

    def reset(self, t_s: float, accel_enu_m_s2: Vec3) -> None:
        pack_compensation(self._law.p, self.p, accel_enu_m_s2)
        self._steps.compensated_reset(self._law.p, self._law.m, self._cmds, float(t_s))
        self.last_prediction: Prediction | None = None

    def step(
        self,
        t_s: float,
        state: TranslationalState,
        reference_at: ReferenceAt,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
        active: bool = True,
    ) -> tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics]:
        law = self._law
        law.use(params)
        refs = _NO_REFS if law.sample_in_kernel(reference_at) else self._refs(t_s, reference_at, active)
        law.m[_M_PRED] = math.nan  # (set again once the step has predicted)
        code = self._steps.compensated_step(
            law.p, law.m, self._cmds, float(t_s), _seen(state), refs, _ad(adaptive), float(dt_s), bool(active)
        )
        if code != L.END_NONE:
            if not math.isnan(law.m[_M_PRED]):  # it failed after the prediction, as the reference would
                self.last_prediction = _Law.prediction(law.m[:_M_OUT].tolist())
            law.fail(code, params)
        cmd, adaptive, diag, v = law.result(_M_WORK2 + _WORK2_ACCEL)
        self.last_prediction = _Law.prediction(v)
        return cmd, adaptive, diag

    def _refs(self, t_s: float, reference_at: ReferenceAt, active: bool) -> tuple[float, ...]:
        """The kernel's three reference samples (compensation.sample_refs), sampled here."""
        c = self.p
        if active and c.predict_delay:
            dh, dv = c.horizontal.delay_s, c.vertical.delay_s
            times = (t_s + dh, t_s + dh, t_s + dv)
        else:
            times = (t_s + 0.0, t_s + 0.0, t_s + 0.0)
        refs = _flat_mixed(reference_at, *times)
        if active and (c.invert_lag or c.rate_feedforward):
            k = -1.0 * c.derivative_step_s
            refs += _flat_mixed(reference_at, times[0] + k, times[1] + k, times[2] + k)
            k = 1.0 * c.derivative_step_s
            refs += _flat_mixed(reference_at, times[0] + k, times[1] + k, times[2] + k)
        else:
            refs += refs + refs
        return refs


class CompiledLatencyAwareLoop:
    """offboard.control.latency.LatencyAwareOuterLoop, compiled (the same interface)."""

    def __init__(self, params: LatencyParams, hover_accel_enu_m_s2: Vec3 = (0.0, 0.0, 9.80665)):
        self.p = params
        self.hover = hover_accel_enu_m_s2
        self._steps = _steps()
        self._law = _Law()
        pack_model(self._law.p, params.model_params(), hover_accel_enu_m_s2)
        self._law.p[L.LAT_SETPOINT_DELAY] = params.setpoint_delay_s
        self._law.p[L.LAT_OBSERVER_T] = params.observer_time_constant_s
        self._cmds = np.zeros((_CMDS_ROWS, 4))
        self._anchors = np.zeros((_ANCHOR_ROWS, _ANCHOR_SIZE))
        self.reset()

    def reset(self) -> None:
        self._steps.aware_reset_entry(self._law.m)
        self.last_prediction: Prediction | None = None
        self.last_horizon_s = 0.0

    @property
    def older_samples(self) -> int:
        return int(self._law.m[_M_ST + _ST_OLDER])

    @property
    def observed_bias_m_s2(self) -> Vec3:
        b = self._law.m[_M_ST + _ST_B : _M_ST + _ST_B + 3].tolist()
        return (b[0], b[1], b[2])

    @property
    def thrust_scale_hat(self) -> float:
        return float(self._law.m[_M_ST + _ST_S_HAT])

    def step(
        self,
        now_s: float,
        sampled_s: float,
        state: TranslationalState,
        reference_at: ReferenceAt,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
    ) -> tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics]:
        law = self._law
        law.use(params)
        law.m[_M_PRED] = math.nan  # (set again once the step has predicted)
        ref = _NO_REF if law.sample_in_kernel(reference_at) else flat(reference_at(now_s + self.p.setpoint_delay_s))
        code = self._steps.aware_step_entry(
            law.p, law.m, self._cmds, self._anchors, float(now_s), float(sampled_s), _seen(state), ref,
            _ad(adaptive), float(dt_s),
        )  # fmt: skip
        if code == L.END_NONE or not math.isnan(law.m[_M_PRED]):
            self.last_horizon_s = float(law.m[_M_ST + _ST_HORIZON])
            self.last_prediction = _Law.prediction(law.m[:_M_OUT].tolist())
        if code != L.END_NONE:
            law.fail(code, params)
        cmd, adaptive, diag, _ = law.result(_M_WORK)
        return cmd, adaptive, diag


class Stream(Protocol):
    def write(self, text: str, /) -> Any: ...

    def flush(self) -> Any: ...


class CompiledReference:
    """The phase reference at a flight time (offboard.runner.flight.PhaseReference's call),
    sampled in the kernel where it can be (_Law.sample_in_kernel), else by the reference itself."""

    def __init__(self) -> None:
        self._steps = _steps()
        self._law = _Law()
        self._law.p[L.TWO], self._law.p[L.THREE] = 2.0, 3.0

    def __call__(self, reference_at: ReferenceAt, t_s: float) -> ReferenceSample:
        if not self._law.sample_in_kernel(reference_at):
            return reference_at(t_s)
        r = self._steps.reference_entry(self._law.p, float(t_s))
        return ReferenceSample((r[0], r[1], r[2]), (r[3], r[4], r[5]), (r[6], r[7], r[8]), r[9], r[10], r[11])


class CompiledSetpoint:
    """offboard.link.setpoint.setpoint_from_command (with rates) for one thrust model and range,
    compiled: the same setpoint; where a check fails, the reference's own call (its words)."""

    def __init__(self, model: ThrustModel, limits: ThrustRange, max_tilt_rad: float | None):
        from offboard.kernel import setpoint
        from offboard.link.setpoint import SENT_QUAT_NORM_TOLERANCE, AttitudeSetpoint, setpoint_from_command

        self._of, self._setpoint, self._reference = setpoint.setpoint_of, AttitudeSetpoint, setpoint_from_command
        self.model, self.limits, self.max_tilt_rad = model, limits, max_tilt_rad
        cos_limit = -math.inf if max_tilt_rad is None else math.cos(max_tilt_rad) - 1e-9
        self._args = (model.newtons_per_unit, limits.lo, limits.hi, cos_limit, SENT_QUAT_NORM_TOLERANCE)

    def __call__(self, cmd: AttitudeThrustCommand) -> AttitudeSetpoint:
        ok, w, x, y, z, r0, r1, r2, thrust = self._of(
            cmd.thrust_n, cmd.R_enu_from_flu_d, cmd.rate_flu_rad_s_d, *self._args
        )
        if not ok:
            return self._reference(cmd, self.model, self.limits, max_tilt_rad=self.max_tilt_rad)
        return self._setpoint((w, x, y, z), (r0, r1, r2), thrust)


def warm_up(stream: Stream | None = sys.stderr) -> float | None:
    """Compile the runner's law (or load it from numba's on-disk cache) once per process, before
    a flight needs it. Writes "compiling the outer law (once; cached on disk) ... 7.1 s" to stream
    when it compiles, nothing when the cache serves it; returns the compile time in s, or None."""
    with _WARM_LOCK:  # a fleet's runners ready their laws in their own threads
        return _warm_up(stream)


def _warm_up(stream: Stream | None) -> float | None:
    global _warm
    if _warm:
        return None
    from offboard.kernel.cache import drop_stale_law, timed_compile

    drop_stale_law()
    took = timed_compile(_exercise, stream, "the outer law")
    _warm = True
    return took


_warm = False
_WARM_LOCK = threading.Lock()


def _exercise() -> None:
    """Every entry point once, with the types a flight passes (each ends at once: zero params)."""
    from offboard.control.barrier import PositionBounds
    from offboard.control.compensation import ChannelLag
    from offboard.control.outer_loop import Method
    from offboard.control.position import BacksteppingParams, NominalModel, PDParams
    from offboard.control.thrust_attitude import ThrustLimits
    from offboard.reference.trajectory import Hover

    params = OuterParams(
        Method.ADAPTIVE, PositionBounds((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), NominalModel(), BacksteppingParams(),
        PDParams(), ThrustLimits(),
    )  # fmt: skip
    st = TranslationalState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ref = ReferenceSample((0.0, 0.0, 0.0))
    a = PositionAdaptiveState()
    CompiledOuterStep()(st, ref, params, a, 0.01)
    lag = ChannelLag(0.01, 0.01)
    CompiledCompensatedLoop(CompensationParams(lag, lag), 0.0, (0.0, 0.0, 9.8)).step(
        0.0, st, lambda t: ref, params, a, 0.01, True
    )
    cmd, _, _ = CompiledLatencyAwareLoop(LatencyParams(True, 0.05, 0.0, lag, lag)).step(
        0.0, 0.0, st, lambda t: ref, params, a, 0.01
    )
    from offboard.conversions.thrust_model import ThrustModel
    from offboard.link.setpoint import ThrustRange

    CompiledSetpoint(ThrustModel(1.0, 9.8, 0.5), ThrustRange(), 0.5)(cmd)
    CompiledReference()(Hover().sample, 0.0)
