"""The baseline: the same flight flown by the autopilot's own position controller
(`offboard fly --baseline position`).

One producer for the flight phase (flight.SetpointProducer): every cycle the reference sample of
the phase (take-off / transfer, settle, scenario: the plan the runner makes for our controller)
goes out as SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration feed-forward
and the yaw (offboard.link.position_target), in the vehicle's local frame through the plan's
origin. Nothing else changes: the same set-up, anchoring, engage sequence (the autopilot's
position_baseline() profile: PX4 OFFBOARD; ArduPilot GUIDED, NAV_TAKEOFF after arming when
landed), pacing, failsafes, hand-over and record. The bounds are not a barrier here (the
autopilot does not know them), but leaving the bounds' domain is the same failsafe as for our
controller. The record's outer-law columns (U1, tilt_limited, the attitude setpoint, the
adaptive estimates) are NaN: there is no outer law.
"""

from __future__ import annotations

from typing import Any

from offboard.control.barrier import OutOfBoundsError
from offboard.control.outer_loop import OuterParams
from offboard.control.position import PositionAdaptiveState
from offboard.control.types import ReferenceSample, TranslationalState
from offboard.link.position_target import hold_target, position_target_of
from offboard.link.telemetry import VehicleState
from offboard.runner.cycle import NAN3
from offboard.runner.flight import Lookahead, Produced, Setpoint
from offboard.runner.plan import FlightPlan


def check_in_bounds(st: TranslationalState, params: OuterParams) -> None:
    """Raise OutOfBoundsError, as our barrier does, for a state at or beyond a bound."""
    b = params.bounds
    for axis in range(3):
        x = st.pos_enu_m[axis]
        if not b.lower_m[axis] < x < b.upper_m[axis]:
            raise OutOfBoundsError(axis, x, b.lower_m[axis], b.upper_m[axis])


class PositionBaseline:
    """The reference as the autopilot's position target (see the module docstring)."""

    def safe_setpoint(self, state: VehicleState, plan: FlightPlan) -> Setpoint:
        """Before the flight: stay where you are (the current position and heading, no motion);
        on the ground this asks for nothing that lifts."""
        return hold_target(state.pos_enu_m, state.yaw_enu_rad)

    def produce(
        self,
        st: TranslationalState,
        ref: ReferenceSample,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
        plan: FlightPlan,
        ahead: Lookahead,
    ) -> Produced:
        check_in_bounds(st, params)
        return Produced(position_target_of(ref, plan.origin_enu_m), adaptive, self.estimates(adaptive))

    def start(self, t_s: float) -> None:
        """Nothing to forget: the autopilot's controller keeps its own state."""

    def estimates(self, adaptive: PositionAdaptiveState) -> dict[str, Any]:
        return {"eta_hat_m_s2": NAN3, "disturbance_hat_m_s2": NAN3}
