"""How a flight ended: its outcome and exit code, the faults the runner acts on, and the result
that `Runner.run()` returns (times relative to the runner's start, monotonic clock)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from offboard.runner.cycle import CycleRecord


class Fault(str, Enum):
    STALE_TELEMETRY = "stale_telemetry"
    LOST_HEARTBEAT = "lost_heartbeat"
    LEFT_OFFBOARD = "left_offboard"
    OUT_OF_BOUNDS = "out_of_bounds"
    NON_FINITE = "non_finite_command"
    ESTIMATOR_RESET = "estimator_reset"  # the vehicle's estimate jumped in flight
    TAKEOFF_TIMEOUT = "takeoff_timeout"  # the autopilot's own take-off did not get the vehicle up in time
    INTERRUPTED = "interrupted"
    INTERNAL_ERROR = "internal_error"  # an exception in our own loop (a bug, the law, a record writer)
    FLEET = "fleet"  # another vehicle of the fleet failed: this one holds (offboard.fleet)


DIVERGED = (Fault.OUT_OF_BOUNDS, Fault.NON_FINITE)  # the controller itself gave up (Table 2 "diverged")


class Outcome(str, Enum):
    COMPLETED = "completed"
    FAILSAFE = "failsafe"
    REFUSED = "refused"  # the vehicle refused to arm, to change mode or a parameter
    NO_CONNECTION = "no_connection"
    INTERRUPTED = "interrupted"
    INTERNAL_ERROR = "internal_error"  # our own process failed; the safe action was commanded first


EXIT_CODES = {
    Outcome.COMPLETED: 0,
    Outcome.NO_CONNECTION: 3,
    Outcome.REFUSED: 4,
    Outcome.FAILSAFE: 5,
    Outcome.INTERNAL_ERROR: 6,
    Outcome.INTERRUPTED: 130,
}
EXIT_CODE_SIGTERM = 143  # an interruption by SIGTERM rather than SIGINT


class Abort(Exception):
    """The flight cannot go on (raised by a phase, turned into the result by the runner)."""

    def __init__(self, outcome: Outcome, reason: str):
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason


@dataclass
class Event:
    t_s: float  # since the runner started (monotonic)
    kind: str
    text: str


@dataclass
class FaultReport:
    fault: Fault
    detail: str
    phase: str
    detected_s: float  # monotonic, relative to the runner's start
    action: str
    action_s: float
    last_good_s: float | None = None  # when the thing that went missing was last seen
    confirmed: bool | None = None  # the vehicle confirmed the failsafe mode

    @property
    def latency_s(self) -> float:
        return self.action_s - self.detected_s


@dataclass
class FlightResult:
    outcome: Outcome
    reason: str
    exit_code: int
    autopilot: str | None = None
    events: list[Event] = field(default_factory=list)
    fault: FaultReport | None = None
    rows: list[CycleRecord] = field(default_factory=list)  # one per control cycle flown
    scenario_t0_flight_s: float | None = None
    timing: dict[str, Any] | None = None
    info: dict[str, Any] = field(default_factory=dict)
    wall_time_s: float = 0.0
    t0_monotonic_s: float = 0.0  # the runner's start: events' and the fault's times are relative to it
