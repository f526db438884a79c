"""One vehicle of a fleet in its runner (offboard.fleet has the board and the fleet frame): the
setpoint producer that flies the outer law with the separation term against the others' latest
estimates, and the display that halts the fleet on this vehicle's failsafe.

Each cycle the vehicle's state (its scenario frame, which is the fleet frame) goes on the board,
in lockstep the runner waits there for the others to reach the same scenario time, and the law
is `separated_outer_step` with the others as peers. The runner itself is the single vehicle's:
its phases and failsafes are unchanged, and it asks the board every cycle whether another vehicle
has failed (Runner.peer_fault), which is then this vehicle's fault (Fault.FLEET: hold). A vehicle
on the ground takes off from its formation place (RunnerSettings.takeoff_place_enu_m) once the
board has found the landed vehicles standing where the formation says (offboard.fleet.ground).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

from offboard.config.types import Config
from offboard.control.outer_loop import OuterDiagnostics, OuterParams
from offboard.control.position import PositionAdaptiveState
from offboard.control.separation import SeparationParams, separated_outer_step
from offboard.control.types import AttitudeThrustCommand, ReferenceSample, TranslationalState
from offboard.fleet.formation import FleetBoard
from offboard.fleet.ground import GroundPlace, takeoff_geodetic
from offboard.link.truth import HomePair
from offboard.runner.flight import AttitudeProducer, SetpointProducer, StepFn
from offboard.runner.outcome import Abort, Event, Outcome
from offboard.runner.settings import Law
from offboard.runner.setup import VehicleSetup

HOME_WAIT_S = 3.0  # a landed vehicle's HOME_POSITION, waited for before it is given up as not reported


class SeparatedStep:
    """The outer law of vehicle i with the separation term (a StepFn): publish, wait (lockstep),
    read the peers, fly the law."""

    def __init__(
        self, board: FleetBoard, i: int, sep: SeparationParams, scenario_s: Callable[[], float | None], period_s: float
    ):
        self.board, self.i, self.sep, self.scenario_s, self.period_s = board, i, sep, scenario_s, period_s

    def __call__(
        self,
        st: TranslationalState,
        ref: ReferenceSample,
        params: OuterParams,
        adaptive: PositionAdaptiveState,
        dt_s: float,
    ) -> tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics]:
        t = self.scenario_s()
        self.board.publish(self.i, st.pos_enu_m, st.vel_enu_m_s, t)
        self.board.wait_for_others(self.i, t, self.period_s)
        peers = self.board.peers(self.i)
        cmd, adaptive, diag, term = separated_outer_step(st, ref, params, adaptive, dt_s, peers, self.sep)
        self.board.note_distance(self.i, term.min_distance_m, t)
        return cmd, adaptive, diag


def fleet_producer(
    cfg: Config,
    board: FleetBoard,
    i: int,
    sep: SeparationParams,
    period_s: float,
    idle: Callable[[], object],
    place_enu_m: tuple[float, float] = (0.0, 0.0),
    home: Callable[[], HomePair | None] = lambda: None,
    law: Law = Law.PYTHON,
):
    """The runner's producer_factory for vehicle i: our attitude producer over SeparatedStep,
    made once every vehicle is set up (FleetBoard.gather, `idle()` while waiting: they start
    streaming together). A vehicle on the ground gives the board its place (place_enu_m, the
    fleet frame's, as its plan takes it) and where it stands (its estimate through `home()`,
    HOME_POSITION's global / local pair); when the landed vehicles do not stand where the
    formation says, every vehicle is refused before arming (FleetBoard.ground_refusal)."""

    def make(
        vehicle: VehicleSetup, _step_fn: StepFn, scenario_s: Callable[[], float | None], _log: Callable[[str], None]
    ) -> SetpointProducer:
        place = None
        if vehicle.at_start.landed:
            pair = _home_within(home, idle, HOME_WAIT_S)
            place = GroundPlace(place_enu_m, takeoff_geodetic(vehicle.at_start.pos_enu_m, pair))
        if not board.gather(i, idle, place=place):
            raise Abort(Outcome.NO_CONNECTION, f"vehicle {i}: the other vehicles were not set up in time")
        refusal = board.ground_refusal(sep)
        if refusal is not None:
            raise Abort(Outcome.REFUSED, refusal)
        step = SeparatedStep(board, i, sep, scenario_s, period_s)
        return AttitudeProducer(cfg, vehicle.thrust_model, vehicle.thrust_range, step, law)

    return make


def _home_within(home: Callable[[], HomePair | None], idle: Callable[[], object], wait_s: float) -> HomePair | None:
    """HOME_POSITION's pair (requested at set-up), waited for up to wait_s (the link polled)."""
    deadline = time.monotonic() + wait_s
    while (pair := home()) is None and time.monotonic() < deadline:
        idle()
    return pair


class FleetDisplay:
    """Vehicle i's events as lines `vehicle i: ...` (one lock for the fleet's stream); a failsafe
    of this vehicle halts the board at once, so that the others hold in their next cycle."""

    _lock = threading.Lock()

    def __init__(self, board: FleetBoard, i: int, quiet: bool = False, stream: TextIO | None = None):
        self.board, self.i, self.quiet = board, i, quiet
        self.stream = stream or sys.stderr

    def event(self, ev: Event) -> None:
        if ev.kind == "failsafe":
            self.board.halt(f"vehicle {self.i}: {ev.text}")
        if self.quiet:
            return
        with self._lock:
            self.stream.write(f"vehicle {self.i} [{ev.t_s:8.3f} s] {ev.kind:9s} {ev.text}\n")
            self.stream.flush()

    def status(self, st: dict) -> None:
        """No status line per vehicle (N of them would overwrite each other)."""

    def close(self) -> None:
        pass
