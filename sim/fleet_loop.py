"""In-process closed loop of several vehicles (the fleet's study and test): each vehicle's outer
law with the separation term (offboard.control.separation) at outer_hz over its own airframe,
the way sim.closed_loop flies one. Each law sees the others as they were `peer_delay_steps`
outer periods before (the telemetry's age), extrapolated by their velocity over that age.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from offboard.config.types import Config
from offboard.control.barrier import OutOfBoundsError
from offboard.control.outer_loop import Method, NonFiniteCommandError
from offboard.control.position import PositionAdaptiveState
from offboard.control.separation import Peer, SeparationParams, separated_outer_step
from offboard.control.types import AttitudeThrustCommand, TranslationalState
from offboard.records.record import COLUMNS, Record
from sim.airframe import Airframe, AirframeRates
from sim.closed_loop import _row, identified_inner_loop, initial_plant_state


@dataclass
class FleetRun:
    """Per vehicle its record (offboard.records.record.COLUMNS); per step the smallest true distance
    between any two vehicles and whether any separation term was active; the bound violations
    (vehicle, time) and how the run ended."""

    records: list[Record]
    t_s: list[float] = field(default_factory=list)
    min_distance_m: list[float] = field(default_factory=list)
    active: list[bool] = field(default_factory=list)
    bound_violations: list[tuple[int, float]] = field(default_factory=list)
    diverged: str = ""

    @property
    def min_separation_m(self) -> float:
        return min(self.min_distance_m) if self.min_distance_m else math.nan


def run_fleet(configs: list[Config], sep: SeparationParams, peer_delay_steps: int = 2) -> FleetRun:
    """Fly every config's scenario at once (Method 1), for the first config's duration."""
    cfg0 = configs[0]
    dt = 1.0 / cfg0.rates.outer_hz
    frames = [_Vehicle(c) for c in configs]
    run = FleetRun([v.record for v in frames])
    history: list[list[TranslationalState]] = []
    n_steps = int(round(cfg0.duration_s * cfg0.rates.outer_hz))
    for k in range(n_steps + 1):
        t = k * dt
        now = [v.airframe.translational() for v in frames]
        history.append(now)
        seen = history[max(0, k - peer_delay_steps)]
        age = (k - max(0, k - peer_delay_steps)) * dt
        run.t_s.append(t)
        run.min_distance_m.append(_closest(now))
        any_active = False
        for i, v in enumerate(frames):
            peers = tuple(Peer(s.pos_enu_m, s.vel_enu_m_s, age) for j, s in enumerate(seen) if j != i)
            if not v.cfg.bounds.contains(now[i].pos_enu_m):
                run.bound_violations.append((i, t))
            try:
                any_active |= v.step(t, now[i], peers, sep, dt)
            except (OutOfBoundsError, NonFiniteCommandError, ArithmeticError, ValueError) as exc:
                run.diverged = f"vehicle {i} at {t:.2f} s: {type(exc).__name__}: {exc}"
                return run
        run.active.append(any_active)
        if k < n_steps:
            for v in frames:
                assert v.cmd is not None
                v.airframe.advance(v.cmd, dt)
    return run


class _Vehicle:
    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.params = cfg.outer_params(Method.ADAPTIVE)
        self.airframe = Airframe(
            cfg.plant,
            cfg.attitude,
            AirframeRates(cfg.rates.inner_hz, cfg.rates.plant_hz),
            initial_plant_state(cfg),
            0.0,
            identified_inner_loop(cfg),
        )
        self.adaptive = PositionAdaptiveState()
        self.record = Record(COLUMNS)
        self.cmd: AttitudeThrustCommand | None = None

    def step(self, t: float, st: TranslationalState, peers: tuple[Peer, ...], sep: SeparationParams, dt: float) -> bool:
        """One outer period: the command held over the next; whether the separation acted."""
        ref = self.cfg.reference.sample(t)
        cmd, self.adaptive, diag, term = separated_outer_step(st, ref, self.params, self.adaptive, dt, peers, sep)
        self.cmd = cmd
        self.record.append(_row(t, self.airframe.state, ref, cmd, self.airframe, self.adaptive, diag.tilt_limited))
        return term.active


def _closest(states: list[TranslationalState]) -> float:
    best = math.inf
    for i in range(len(states)):
        for j in range(i + 1, len(states)):
            best = min(best, math.dist(states[i].pos_enu_m, states[j].pos_enu_m))
    return best
