"""The flight plan: a pure function of the vehicle's state at set-up and the config.

Bounds and references are relative to the take-off point (a landed vehicle's position; PX4's
local z on the ground is not 0), raised by runner.origin_altitude_m, the take-off point at the
scenario frame's (x, y) = RunnerSettings.takeoff_place_enu_m ((0, 0) for one vehicle, a fleet's
vehicle its formation offset: `landed_origin`); a vehicle already flying is
taken to be at the scenario's initial position (or, with airborne_anchor = home, the origin is
HOME_POSITION). A vehicle away from the initial position first takes off / transfers there over
a quintic blend inside bounds widened to contain its start, then settles. The engage steps are the
autopilot's order minus what the vehicle already is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config.types import Config
from offboard.control.barrier import PositionBounds
from offboard.control.linalg import Vec3
from offboard.control.outer_loop import Method, OuterParams
from offboard.control.types import ReferenceSample
from offboard.conversions import frames
from offboard.link.autopilot import Autopilot
from offboard.reference.trajectory import Blend, Hover
from offboard.runner.settings import AirborneAnchor, RunnerSettings

TRANSFER_MARGIN_M = 0.5  # the transfer's bounds reach this far beyond its start
MIN_TRANSFER_S = 2.0
QUINTIC_PEAK_SPEED_FACTOR = 1.875  # a quintic blend's peak speed is 1.875 d / T


class Reference(Protocol):
    def sample(self, t_s: float) -> ReferenceSample: ...


class EngageStep(str, Enum):
    ARM = "arm"
    OFFBOARD = "offboard"  # the autopilot's offboard mode (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS)
    TAKEOFF = "takeoff"  # MAV_CMD_NAV_TAKEOFF (the position baseline on ArduPilot, landed)


@dataclass(frozen=True)
class VehicleAtStart:
    """What set-up saw: world ENU position (m) and heading (rad), the heartbeat's arming state and
    custom mode, EXTENDED_SYS_STATE's landed state (None when not reported), HOME_POSITION."""

    pos_enu_m: Vec3
    yaw_enu_rad: float
    armed: bool
    custom_mode: int
    landed_state: int | None = None
    home_enu_m: Vec3 | None = None

    @property
    def landed(self) -> bool:
        if self.landed_state:  # MAV_LANDED_STATE_UNDEFINED (0) counts as not reported
            return self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        return not self.armed


@dataclass(frozen=True)
class Transfer:
    """Take-off / transfer from the start to the scenario's initial position."""

    duration_s: float
    reference: Reference
    params: OuterParams  # the scenario's, with bounds that contain the start


@dataclass(frozen=True)
class FlightPlan:
    initial_enu_m: Vec3  # the scenario's initial position, scenario frame
    origin_enu_m: Vec3  # the scenario frame's origin in the vehicle's local ENU frame
    origin_note: str  # how it was chosen (for the log)
    anchored_at_vehicle: bool  # re-anchor on the state the flight starts from
    landed_start: bool
    start_scenario_enu_m: Vec3  # where the vehicle is, scenario frame
    transfer: Transfer | None  # None: the scenario starts at once
    params: OuterParams  # the scenario's
    reference: Reference  # the scenario's (with the blend-in of runner.blend_s)
    engage_steps: tuple[EngageStep, ...]
    prestream: bool  # False when the autopilot already applies setpoints in its current mode
    refusal: str | None  # why this vehicle must not be flown as it is, or None
    takeoff_alt_m: float = 0.0  # NAV_TAKEOFF's altitude above the take-off point (the initial height)
    yaw_offset_rad: float = 0.0  # added to every reference yaw: what in-flight estimator resets moved it by

    @property
    def start_error_m(self) -> float:
        """How far the vehicle is from the scenario's initial position."""
        return math.dist(self.start_scenario_enu_m, self.initial_enu_m)

    def shifted(self, delta_enu_m: Vec3, delta_yaw_rad: float) -> FlightPlan:
        """The plan moved with the estimate at an estimator reset in flight, as PX4's own flight
        tasks move their setpoints by the reset's delta: the origin (so the reference and the
        bounds, which are relative to it) by delta_enu_m, the reference's yaw by delta_yaw_rad.
        The vehicle's state relative to the plan is then what it was before the reset."""
        o, d = self.origin_enu_m, delta_enu_m
        yaw = frames.wrap_pi(self.yaw_offset_rad + delta_yaw_rad)
        return replace(self, origin_enu_m=(o[0] + d[0], o[1] + d[1], o[2] + d[2]), yaw_offset_rad=yaw)

    def reanchored(self, pos_enu_m: Vec3) -> FlightPlan:
        """The plan with the origin moved so that `pos_enu_m` is the scenario's initial position."""
        p, i = pos_enu_m, self.initial_enu_m
        return replace(self, origin_enu_m=(p[0] - i[0], p[1] - i[1], p[2] - i[2]), start_scenario_enu_m=i)


def _origin(cfg: Config, s: RunnerSettings, v: VehicleAtStart) -> tuple[Vec3, str, bool]:
    """(origin, how it was chosen, anchored at the vehicle)."""
    alt = s.origin_altitude_m
    if v.landed:
        return landed_origin(v.pos_enu_m, s.takeoff_place_enu_m, alt)
    if s.airborne_anchor is AirborneAnchor.HOME and v.home_enu_m is not None:
        h = v.home_enu_m
        note = f"airborne: home ENU ({h[0]:.2f}, {h[1]:.2f}, {h[2]:.2f}) m + {alt:g} m"
        return (h[0], h[1], h[2] + alt), note, False
    p, init = v.pos_enu_m, cfg.initial_position_enu_m
    origin = (p[0] - init[0], p[1] - init[1], p[2] - init[2])
    return origin, "airborne: the vehicle is at the scenario's initial position", True


def landed_origin(takeoff_enu_m: Vec3, place_enu_m: tuple[float, float], alt_m: float) -> tuple[Vec3, str, bool]:
    """A landed vehicle's origin (local ENU m): the take-off point is the scenario frame's
    (place x, place y) at ground level, the frame's z = 0 alt_m above the ground; so the origin is
    the take-off point minus (place x, place y, 0) plus alt_m up. One vehicle stands at (0, 0);
    a fleet's vehicle i at its formation offset (its place on the ground). (origin, note, False)."""
    p, (px, py) = takeoff_enu_m, place_enu_m
    note = f"landed: take-off point ENU ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m + {alt_m:g} m"
    if (px, py) != (0.0, 0.0):
        note += f", standing at the scenario frame's ({px:.2f}, {py:.2f}) m"
    return (p[0] - px, p[1] - py, p[2] + alt_m), note, False


def _transfer(cfg: Config, s: RunnerSettings, params: OuterParams, start: Vec3, yaw0: float) -> Transfer:
    init = cfg.initial_position_enu_m
    lo = tuple(min(cfg.bounds.lower_m[i], start[i] - TRANSFER_MARGIN_M) for i in range(3))
    hi = tuple(max(cfg.bounds.upper_m[i], start[i] + TRANSFER_MARGIN_M) for i in range(3))
    bounds = PositionBounds((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2]), cfg.bounds.form)
    duration = max(MIN_TRANSFER_S, QUINTIC_PEAK_SPEED_FACTOR * math.dist(start, init) / s.transfer_speed_m_s)
    yaw1 = yaw0 + frames.wrap_pi(cfg.initial_yaw_enu_rad - yaw0)
    ref = Blend(Hover(start, yaw0), Hover(init, yaw1), 0.0, duration)
    return Transfer(duration, ref, replace(params, bounds=bounds))


def from_where_it_is(
    cfg: Config, s: RunnerSettings, plan: FlightPlan, pos_enu_m: Vec3, yaw_enu_rad: float
) -> FlightPlan:
    """The plan with its transfer made again from the vehicle's position now, the origin kept: after
    the autopilot's own take-off the flight starts from where the vehicle is, not from the ground
    point (a reference starting below the vehicle would pull it down), and the take-off point stays
    the scenario's origin. Always a transfer (at least MIN_TRANSFER_S) and the settle: the vehicle
    is still moving a little when its take-off ends."""
    o = plan.origin_enu_m
    start = (pos_enu_m[0] - o[0], pos_enu_m[1] - o[1], pos_enu_m[2] - o[2])
    return replace(plan, start_scenario_enu_m=start, transfer=_transfer(cfg, s, plan.params, start, yaw_enu_rad))


def engage_steps(ap: Autopilot, armed: bool, custom_mode: int, landed: bool = False) -> tuple[EngageStep, ...]:
    """The autopilot's engage order without the steps the vehicle has already taken; then the
    autopilot's own take-off where its profile needs one for a landed start."""
    steps = tuple(
        EngageStep(step)
        for step in ap.engage_order
        if not (step == EngageStep.ARM and armed) and not (step == EngageStep.OFFBOARD and ap.is_offboard(custom_mode))
    )
    steps = steps or (EngageStep.OFFBOARD,)
    if ap.takeoff_when_landed and landed:
        steps += (EngageStep.TAKEOFF,)
    return steps


def make_plan(cfg: Config, s: RunnerSettings, ap: Autopilot, v: VehicleAtStart) -> FlightPlan:
    """The plan for this vehicle; `refusal` is set when it is already armed in its offboard mode
    (someone else may be flying it)."""
    refusal = None
    if v.armed and ap.is_offboard(v.custom_mode) and not ap.offboard_holds_position:
        refusal = f"vehicle is already armed in {ap.offboard_name}: switch it to a hold mode first"
    origin, note, at_vehicle = _origin(cfg, s, v)
    start = (v.pos_enu_m[0] - origin[0], v.pos_enu_m[1] - origin[1], v.pos_enu_m[2] - origin[2])
    params = cfg.outer_params(Method.ADAPTIVE)
    init = cfg.initial_position_enu_m
    needs_transfer = math.dist(start, init) > s.settle_tolerance_m
    reference: Reference = cfg.reference
    if s.blend_s > 0:
        reference = Blend(Hover(init, cfg.initial_yaw_enu_rad), cfg.reference, 0.0, s.blend_s)
    return FlightPlan(
        initial_enu_m=init,
        origin_enu_m=origin,
        origin_note=note,
        anchored_at_vehicle=at_vehicle,
        landed_start=v.landed,
        start_scenario_enu_m=start,
        transfer=_transfer(cfg, s, params, start, v.yaw_enu_rad) if needs_transfer else None,
        params=params,
        reference=reference,
        engage_steps=engage_steps(ap, v.armed, v.custom_mode, v.landed),
        prestream=not (v.armed and ap.applies_setpoints_in(v.custom_mode)),
        refusal=refusal,
        takeoff_alt_m=s.origin_altitude_m + init[2],
    )
