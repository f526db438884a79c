"""The typed configuration that `offboard.config.loading.load` returns: `Config` (a loaded preset,
its reference, bounds, models, gains and the validated raw tables) and its `Rates`."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from offboard.config.plant_params import PlantParams
from offboard.control.attitude import AttitudeParams
from offboard.control.barrier import PositionBounds
from offboard.control.compensation import CompensationParams
from offboard.control.corridor import Corridor
from offboard.control.latency import LatencyParams
from offboard.control.outer_loop import Method, OuterParams
from offboard.control.position import BacksteppingParams, NominalModel, PDParams
from offboard.control.thrust_attitude import ThrustLimits
from offboard.reference import trajectory as traj


@dataclass(frozen=True)
class Rates:
    outer_hz: float
    inner_hz: float
    plant_hz: float


@dataclass(frozen=True)
class Config:
    """A loaded preset. `tables` keeps the validated raw values (for records and the runner)."""

    path: str
    preset: str
    duration_s: float
    reference: traj.Reference
    initial_position_enu_m: tuple[float, float, float]
    initial_yaw_enu_rad: float
    bounds: PositionBounds
    model: NominalModel
    plant: PlantParams
    limits: ThrustLimits
    rates: Rates
    backstepping: BacksteppingParams
    pd: PDParams
    attitude: AttitudeParams
    tables: dict = field(repr=False, default_factory=dict)
    given_sections: frozenset[str] = frozenset()  # the tables the file, preset or overrides gave
    compensation: CompensationParams | None = None  # the autopilot's loop in the outer loop (None: off)
    margin_warning: str = ""  # why the barrier's margin does not hold ([scenario] barrier_margin = "report")
    corridor: Corridor | None = None  # moving bounds inside `bounds` ([corridor]; None: fixed bounds)
    latency: LatencyParams | None = None  # the link's age in the law and the margin ([latency]; None: not)

    def outer_params(self, method: Method) -> OuterParams:
        return OuterParams(method, self.bounds, self.model, self.backstepping, self.pd, self.limits)

    def with_plant(self, **changes) -> Config:
        """A copy with true-plant fields replaced (for robustness studies)."""
        return replace(self, plant=replace(self.plant, **changes))
