"""Several vehicles: each vehicle's config from the fleet's, the separation parameters, and the
board the vehicles' runners share (`offboard fleet`, `offboard sim --vehicles N`).

The fleet frame. Vehicle i flies the config's reference, bounds and initial position moved by
[fleet] offsets_m[i] and its reference started time_offsets_s[i] later (or its own config file,
whose frame is the same common one). Each runner's scenario frame is the fleet frame: a vehicle
started in the air is anchored where it is as its own initial position (runner.airborne_anchor =
"vehicle"), so the vehicles must start at their formation places relative to each other; that is
what the simulated fleet does by default. A vehicle on the ground is taken to stand at its
formation place: its take-off point is the fleet frame's (offset x, offset y) at ground level
(`takeoff_place`, RunnerSettings.takeoff_place_enu_m), and it takes off and transfers to its
initial position; before anything is armed the vehicles' HOME_POSITIONs are checked against the
formation (offboard.fleet.ground, `FleetBoard.ground_refusal`).

The board. Each vehicle's runner publishes its state (fleet frame) every cycle and reads the
others' latest as separation peers (offboard.control.separation), extrapolated over their age.
A fault on any vehicle (a failsafe, a refusal, a lost link, our own error) halts the board, and
every other vehicle's runner then takes the hold (Fault.FLEET). The vehicles start together: each
runner, once its vehicle is set up, waits for the others' (`gather`) before it streams, so that
the scenario clocks (which the formation's time offsets are relative to) start within the
engage times of each other (a fleet started on the ground: the take-offs start together, the
scenario clocks each after its own transfer and settle). In lockstep (simulated vehicles driven
by our setpoints) the runners also wait for each other every cycle, so that the vehicles'
scenario clocks stay within a period of each other: until every other running vehicle has
reached the same scenario time (at most LOCKSTEP_WAIT_S of wall time: the waiting vehicle flies
its last setpoint meanwhile).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from offboard.command.errors import ConfigError
from offboard.config.types import Config
from offboard.control.barrier import PositionBounds
from offboard.control.linalg import Vec3
from offboard.control.separation import Peer, SeparationParams
from offboard.fleet.ground import GroundPlace, check_ground_places
from offboard.reference.trajectory import Shifted

MAX_VEHICLES = 16
# the longest a lockstep runner waits for the others in one cycle: its vehicle flies the last
# setpoint meanwhile (in real time after 75 ms without one), so the wait must stay short
LOCKSTEP_WAIT_S = 0.2
GATHER_TIMEOUT_S = 180.0  # the longest a vehicle set up waits for the others' set-up (ArduPilot: ~40 s EKF)


def separation_params(cfg: Config, max_age_s: float) -> SeparationParams:
    f = cfg.tables["fleet"]
    return SeparationParams(
        f["min_separation_m"],
        f["margin_m"],
        f["activation_m"],
        f["gain_m2_s2"],
        f["damping_1_s"],
        f["approach_accel_max_m_s2"],
        max_age_s,
    )


def offset_of(cfg: Config, i: int) -> tuple[Vec3, float]:
    """Vehicle i's formation offset and time offset (zero beyond the lists)."""
    f = cfg.tables["fleet"]
    offsets, times = f["offsets_m"], f["time_offsets_s"]
    off = offsets[i] if i < len(offsets) else (0.0, 0.0, 0.0)
    return off, (times[i] if i < len(times) else 0.0)


def takeoff_place(cfg: Config, i: int) -> tuple[float, float]:
    """Where vehicle i stands if it starts on the ground: its formation offset's (x, y), fleet
    frame m (RunnerSettings.takeoff_place_enu_m)."""
    off, _t0 = offset_of(cfg, i)
    return (float(off[0]), float(off[1]))


def vehicle_config(cfg: Config, i: int) -> Config:
    """Vehicle i's config: reference, bounds and initial position moved by its offset, the
    reference started its time offset later."""
    off, t0 = offset_of(cfg, i)
    if off == (0.0, 0.0, 0.0) and t0 == 0.0:
        return cfg
    b = cfg.bounds
    return replace(
        cfg,
        reference=Shifted(cfg.reference, off, t0),
        bounds=PositionBounds(_moved(b.lower_m, off), _moved(b.upper_m, off), b.form),
        initial_position_enu_m=_moved(cfg.initial_position_enu_m, off),
    )


def _moved(p: Vec3, off: Vec3) -> Vec3:
    return (p[0] + off[0], p[1] + off[1], p[2] + off[2])


def fleet_configs(configs: list[Config], n: int) -> list[Config]:
    """The n vehicles' configs: one config moved by each offset of its [fleet] table, or one config
    file per vehicle (each moved by its own offsets_m[i], usually none). Refused (ConfigError):
    fewer than 2 or more than MAX_VEHICLES vehicles, a count that matches neither, initial
    positions closer than the separation allows, [compensation] (its loop is not the
    separation's)."""
    if not 2 <= n <= MAX_VEHICLES:
        raise ConfigError(f"a fleet has 2 to {MAX_VEHICLES} vehicles, got {n}")
    if len(configs) not in (1, n):
        raise ConfigError(f"{len(configs)} configs for {n} vehicles: give one, or one per vehicle")
    out = [vehicle_config(configs[0] if len(configs) == 1 else configs[i], i) for i in range(n)]
    for i, c in enumerate(out):
        if c.compensation is not None:
            raise ConfigError(f"vehicle {i}: [compensation] cannot fly in a fleet (the separation acts on the law)")
    sep = separation_params(out[0], 1.0)
    for i in range(n):
        for j in range(i + 1, n):
            d = math.dist(out[i].initial_position_enu_m, out[j].initial_position_enu_m)
            if d <= sep.min_separation_m + sep.margin_m:
                raise ConfigError(
                    f"vehicles {i} and {j} start {d:.2f} m apart, inside fleet.min_separation_m "
                    f"{sep.min_separation_m:g} m + margin_m {sep.margin_m:g} m: set fleet.offsets_m"
                )
    return out


@dataclass(frozen=True)
class Published:
    """One vehicle's latest: fleet-frame position and velocity, when it was published
    (monotonic), its scenario time (None before the scenario), whether it is done flying."""

    pos_enu_m: Vec3
    vel_enu_m_s: Vec3
    mono_s: float
    scenario_s: float | None
    done: bool = False


class FleetBoard:
    """What the vehicles' runners share (thread-safe): each one's latest state, the halt."""

    def __init__(self, n: int, lockstep: bool, clock: Callable[[], float] = time.monotonic):
        self.n = n
        self.lockstep = lockstep
        self.clock = clock
        self._latest: dict[int, Published] = {}
        self._stopped: set[int] = set()  # finished or failed: not waited for
        self._gathered: set[int] = set()  # set up and waiting to start together
        self._halt: str | None = None
        self._cond = threading.Condition()
        self.t0_s = clock()
        self.samples: list[tuple[float, int, float, float]] = []
        self.min_distance_m = math.inf  # the smallest distance any vehicle saw to a peer (estimates)
        self.waits = 0  # lockstep waits that ran out (LOCKSTEP_WAIT_S)
        self._places: dict[int, GroundPlace] = {}  # the landed vehicles' places, given at gather
        self._ground_checked = False
        self.ground_refusal_text: str | None = None
        self.ground_notes: list[str] = []

    @property
    def halted(self) -> str | None:
        """Why the fleet holds (the first vehicle's fault), or None."""
        with self._cond:
            return self._halt

    def halt(self, reason: str) -> None:
        with self._cond:
            if self._halt is None:
                self._halt = reason
            self._cond.notify_all()

    def stop(self, i: int) -> None:
        """Vehicle i flies no more (finished or failed): not waited for; its last position stays
        a peer of the others (a vehicle holding where it ended)."""
        with self._cond:
            self._stopped.add(i)
            last = self._latest.get(i)
            if last is not None:
                self._latest[i] = replace(last, vel_enu_m_s=(0.0, 0.0, 0.0), done=True)
            self._cond.notify_all()

    def publish(self, i: int, pos_enu_m: Vec3, vel_enu_m_s: Vec3, scenario_s: float | None) -> None:
        with self._cond:
            self._latest[i] = Published(pos_enu_m, vel_enu_m_s, self.clock(), scenario_s)
            self._cond.notify_all()

    def peers(self, i: int) -> tuple[Peer, ...]:
        """The others' latest, as separation peers (a stopped one at rest, not aged)."""
        now = self.clock()
        with self._cond:
            items = [(j, p) for j, p in self._latest.items() if j != i]
        out = tuple(Peer(p.pos_enu_m, p.vel_enu_m_s, 0.0 if p.done else now - p.mono_s) for _j, p in items)
        return out

    def note_distance(self, i: int, d_m: float, scenario_s: float | None) -> None:
        """Vehicle i's smallest distance to a peer this cycle (its estimates): the record of the
        separation over time (`samples`: seconds since the board was made, vehicle, distance,
        the vehicle's scenario time or NaN before its scenario)."""
        with self._cond:
            self.min_distance_m = min(self.min_distance_m, d_m)
            t_s = math.nan if scenario_s is None else scenario_s
            self.samples.append((self.clock() - self.t0_s, i, d_m, t_s))

    def gather(
        self, i: int, idle: Callable[[], object], timeout_s: float = GATHER_TIMEOUT_S, place: GroundPlace | None = None
    ) -> bool:
        """Vehicle i is set up (connected, ready, planned): wait until every other vehicle is too
        (or has stopped, or the fleet halts), so that they all start streaming together and their
        scenario clocks start within the engage times of each other. `idle()` meanwhile (its
        link polled: heartbeats and telemetry keep arriving). `place`: a landed vehicle's, for
        `ground_refusal`. False on the timeout."""
        deadline = self.clock() + timeout_s
        with self._cond:
            if place is not None:
                self._places[i] = place
            self._gathered.add(i)
            self._cond.notify_all()
        while True:
            with self._cond:
                if self._halt is not None or len(self._gathered | self._stopped) >= self.n:
                    return True
            if self.clock() > deadline:
                return False
            idle()

    def ground_refusal(self, sep: SeparationParams) -> str | None:
        """After `gather`: why the landed vehicles must not take off (they do not stand where the
        formation says, or too close: offboard.fleet.ground), or None. Judged once, on every
        place given, so that every vehicle refuses with the same line."""
        with self._cond:
            if not self._ground_checked:
                self._ground_checked = True
                self.ground_refusal_text, self.ground_notes = check_ground_places(dict(self._places), sep)
            return self.ground_refusal_text

    def wait_for_others(self, i: int, scenario_s: float | None, period_s: float) -> None:
        """Lockstep: until every other running vehicle has reached scenario time scenario_s (a
        period's tolerance), the fleet halts, or LOCKSTEP_WAIT_S passes."""
        if not self.lockstep or scenario_s is None:
            return
        deadline = self.clock() + LOCKSTEP_WAIT_S

        def behind() -> bool:
            for j in range(self.n):
                if j == i or j in self._stopped:
                    continue
                p = self._latest.get(j)
                if p is None or p.scenario_s is None or p.scenario_s < scenario_s - 0.5 * period_s:
                    return True
            return False

        with self._cond:
            while self._halt is None and behind():
                left = deadline - self.clock()
                if left <= 0:
                    self.waits += 1
                    return
                self._cond.wait(min(left, 0.05))
