"""The excitation flight's setpoint producer (`offboard identify --connect`).

The runner's one sequence (readiness, arming, take-off / transfer, settle, hand-over, every
failsafe) with the scenario replaced by the excitation phase: the scenario's reference is a hover
at the initial position (offboard_cli.identify builds that config), our outer law holds it
(flight.AttitudeProducer), and during the scenario this producer adds the excitation's offset
(offboard.reference.excitation) to the law's setpoint: roll and pitch to its ZYX Euler angles (NED/FRD), yaw
as a turn about the body's own thrust axis (the thrust direction, and so the position law's force,
is unchanged), the thrust as a fraction of the hover thrust. The law's body-rate feed-forward is
sent as it is. A setpoint the offset would push past the tilt limit or the thrust range goes out
without the offset. Before and after the scenario (and once the radius stop fired) the law's
setpoint goes out unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from offboard.control.linalg import mat_mul
from offboard.control.outer_loop import OuterParams
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import ReferenceSample, TranslationalState
from offboard.conversions import frames
from offboard.link.setpoint import AttitudeSetpoint, InvalidSetpointError, ThrustRange, validate
from offboard.link.telemetry import VehicleState
from offboard.reference.excitation import ExcitationRun, Offset
from offboard.runner.flight import AttitudeProducer, Produced, Setpoint
from offboard.runner.plan import FlightPlan


def excited_setpoint(
    sp: AttitudeSetpoint, off: Offset, hover_thrust_norm: float, thrust_range: ThrustRange, max_tilt_rad: float
) -> AttitudeSetpoint | None:
    """The law's setpoint with the offset added, or None when that would leave the tilt limit or
    the thrust range (the law's setpoint is then sent as it is)."""
    R = frames.matrix_from_quat_wxyz(sp.q_wxyz_ned_frd)
    roll, pitch, yaw = frames.euler_zyx_from_matrix(R)
    R = frames.matrix_from_euler_zyx(roll + off.roll_rad, pitch + off.pitch_rad, yaw)
    if off.yaw_rad:
        R = mat_mul(R, frames.matrix_from_euler_zyx(0.0, 0.0, off.yaw_rad))  # about body z
    thrust = sp.thrust_norm + off.thrust_fraction * hover_thrust_norm
    if not thrust_range.lo <= thrust <= thrust_range.hi:
        return None
    out = AttitudeSetpoint(frames.quat_wxyz_from_matrix(R), sp.rate_frd_rad_s, thrust)
    try:
        validate(out, max_tilt_rad)
    except InvalidSetpointError:
        return None
    return out


class ExcitationProducer:
    """Our law holding the hover point, plus the excitation during the scenario (module docstring).

    scenario_time: the scenario's time of the state being flown, None before the scenario
    (FlightControl.scenario_time_s); log(text): a progress line.
    """

    def __init__(
        self,
        law: AttitudeProducer,
        run: ExcitationRun,
        scenario_time: Callable[[], float | None],
        log: Callable[[str], None],
    ):
        self.law = law
        self.run = run
        self.scenario_time = scenario_time
        self.log = log
        self.skipped = 0  # cycles sent without the offset (tilt or thrust limit)

    def safe_setpoint(self, state: VehicleState, plan: FlightPlan) -> Setpoint:
        return self.law.safe_setpoint(state, plan)

    def start(self, t_s: float) -> None:
        """The flight clock (re)starts: forwarded to the law where it keeps state of its own (the
        compensated loop of item 5 on the main line)."""
        start = getattr(self.law, "start", None)
        if start is not None:
            start(t_s)

    def estimates(self, adaptive: PositionAdaptiveState) -> dict[str, Any]:
        return self.law.estimates(adaptive)

    def produce(
        self,
        st: TranslationalState,
        ref: ReferenceSample,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
        plan: FlightPlan,
        *more: Any,
    ) -> Produced:
        """The law's setpoint plus the excitation. `more`: whatever else the flight passes the
        producer (the main line's Lookahead), handed to the law as it is."""
        produced = self.law.produce(st, ref, params, adaptive, dt_s, plan, *more)
        t = self.scenario_time()
        if t is None:
            return produced
        off, notes = self.run.step(t, math.dist(st.pos_enu_m, plan.initial_enu_m))
        for note in notes:
            self.log(note)
        sp = produced.setpoint
        if off.is_zero or not isinstance(sp, AttitudeSetpoint):
            return produced
        law = self.law
        excited = excited_setpoint(
            sp, off, law.thrust_model.hover_thrust_norm, law.thrust_range, law.cfg.limits.max_tilt_rad
        )
        if excited is None:
            self.skipped += 1
            return produced
        fields = {**produced.fields, "q_wxyz_ned_frd": excited.q_wxyz_ned_frd, "thrust_norm": excited.thrust_norm}
        return Produced(excited, produced.adaptive, fields)
