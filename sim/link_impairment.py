"""The link between the outer law and the vehicle, as the in-process loop models it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LinkImpairment:
    """What the MAVLink loop does to the in-process loop between the outer law and the vehicle.

    Latencies and jitters in s (jitter: an extra delay drawn uniformly from [0, jitter] per
    sample, never reordering samples), losses as probabilities per sample: a lost setpoint leaves
    the vehicle holding the last one it received, a lost telemetry sample leaves the law with the
    last one it saw. `seed` draws the impairment's own random numbers. The failsafe rules are the
    runner's and the vehicle's: telemetry older than `stale_telemetry_s` commands a hold, and a
    setpoint gap longer than `setpoint_timeout_s` is the autopilot's offboard loss; either ends
    the flight as a failsafe (BatchRecord.failsafe), not as a divergence.
    """

    telemetry_latency_s: float = 0.0
    telemetry_jitter_s: float = 0.0
    telemetry_loss: float = 0.0
    setpoint_latency_s: float = 0.0
    setpoint_jitter_s: float = 0.0
    setpoint_loss: float = 0.0
    stale_telemetry_s: float = 0.2
    setpoint_timeout_s: float = 0.5
    seed: int = 0

    @property
    def is_ideal(self) -> bool:
        return (
            self.telemetry_latency_s == self.telemetry_jitter_s == self.telemetry_loss == 0.0
            and self.setpoint_latency_s == self.setpoint_jitter_s == self.setpoint_loss == 0.0
        )


IDEAL_LINK = LinkImpairment()

# Each field's range (inclusive): probabilities for the losses; for the times, a link that delays
# by more than MAX_LINK_S s (or a failsafe rule that waits that long) is not a link any more (the
# runner's own telemetry_max_age_s and heartbeat timeouts are at most 10 s: offboard.config.schema.RANGES).
MAX_LINK_S = 10.0
MAX_SEED = 2**63 - 1
FIELD_RANGES: dict[str, tuple[float, float]] = {
    "telemetry_latency_s": (0.0, MAX_LINK_S),
    "telemetry_jitter_s": (0.0, MAX_LINK_S),
    "telemetry_loss": (0.0, 1.0),
    "setpoint_latency_s": (0.0, MAX_LINK_S),
    "setpoint_jitter_s": (0.0, MAX_LINK_S),
    "setpoint_loss": (0.0, 1.0),
    "stale_telemetry_s": (0.0, MAX_LINK_S),  # and > 0: a rule that trips on every sample
    "setpoint_timeout_s": (0.0, MAX_LINK_S),  # and > 0
    "seed": (0, MAX_SEED),
}
POSITIVE_FIELDS = ("stale_telemetry_s", "setpoint_timeout_s")


def field_problem(name: str, value: float) -> str:
    """Why `value` cannot be the field `name` ("" when it can): outside FIELD_RANGES, not finite,
    not an integer seed."""
    lo, hi = FIELD_RANGES[name]
    if name == "seed":
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            return f"must be an integer from 0 to 2**63 - 1, got {value!r}"
        return ""
    unit = "" if name.endswith("_loss") else " s"
    what = "a probability, " if name.endswith("_loss") else ""
    if not (lo <= value <= hi) or (name in POSITIVE_FIELDS and not value > 0.0):  # NaN too
        low = f"> {lo:g}" if name in POSITIVE_FIELDS else f">= {lo:g}"
        return f"{what}must be {low} and <= {hi:g}{unit}, got {value!r}"
    return ""


def checked(fields: dict) -> LinkImpairment:
    """The fields as a LinkImpairment, each in its range (ValueError naming the first that is not)."""
    for name, value in fields.items():
        if name not in FIELD_RANGES:
            raise ValueError(f"{name}: not a link field (known: {', '.join(FIELD_RANGES)})")
        problem = field_problem(name, value)
        if problem:
            raise ValueError(f"{name}: {problem}")
    return LinkImpairment(**fields)


@dataclass(frozen=True)
class ImpairmentDraws:
    """The random numbers one impaired flight uses, drawn up front in a fixed order so that the
    reference loop and the compiled kernel fly the same link: per outer tick, U[0, 1) for the
    telemetry sample's jitter, its loss, the setpoint's jitter, its loss."""

    telemetry_jitter_u: np.ndarray
    telemetry_lost: np.ndarray  # bool
    setpoint_jitter_u: np.ndarray
    setpoint_lost: np.ndarray  # bool


def draw(imp: LinkImpairment, n_ticks: int) -> ImpairmentDraws:
    rng = np.random.default_rng(imp.seed)
    tj, tl, sj, sl = (rng.random(n_ticks) for _ in range(4))
    return ImpairmentDraws(tj, tl < imp.telemetry_loss, sj, sl < imp.setpoint_loss)


def arrival_times_s(dt_s: float, latency_s: float, jitter_s: float, u: np.ndarray) -> np.ndarray:
    """When each tick's sample (sent at k dt) arrives: latency plus its jitter, and never before
    the sample sent ahead of it (a link that delays does not reorder here; the runner drops
    reordered telemetry anyway)."""
    a = np.arange(len(u)) * dt_s + latency_s + jitter_s * u
    return np.maximum.accumulate(a) if len(a) else a


ARRIVAL_TOLERANCE_S = 1e-9  # a sample due exactly on a tick arrives on that tick


class ImpairedLink:
    """The link of one flight, tick by tick (outer period dt_s): which telemetry sample the law
    sees at tick j, and which setpoint the vehicle holds at a given time.

    Telemetry: the newest sample that has arrived by t_j; before any has, the state the vehicle
    started in, from the stream before the scenario: `telemetry_latency_s` old, and never younger
    than the scenario's start (the vehicle rests there until t = 0).
    Setpoints: the vehicle holds the newest that has arrived, and before any has, the hover
    command it was given before the scenario (`initial`)."""

    def __init__(self, imp: LinkImpairment, dt_s: float, n_ticks: int, initial_command):
        d = draw(imp, n_ticks)
        self.imp, self.dt_s = imp, dt_s
        tel_lat, tel_jit, sp_lat, sp_jit = (
            imp.telemetry_latency_s,
            imp.telemetry_jitter_s,
            imp.setpoint_latency_s,
            imp.setpoint_jitter_s,
        )
        self._telemetry_arrival = arrival_times_s(dt_s, tel_lat, tel_jit, d.telemetry_jitter_u)
        self._telemetry_lost = d.telemetry_lost
        self._setpoint_arrival = arrival_times_s(dt_s, sp_lat, sp_jit, d.setpoint_jitter_u)
        self._setpoint_lost = d.setpoint_lost
        self._next_sample = 0  # the first telemetry sample not yet arrived
        self.sample = -1  # the newest arrived sample (-1: the state before the scenario)
        self._sent: list[tuple[float, object]] = []  # setpoints in flight: (arrival, command)
        self.command = initial_command
        self.command_received_s = 0.0

    def telemetry_at(self, j: int) -> tuple[int, float]:
        """(index of the sample the law sees at tick j, -1 for the initial state; its age in s)."""
        t = j * self.dt_s + ARRIVAL_TOLERANCE_S
        while self._next_sample <= j and self._telemetry_arrival[self._next_sample] <= t:
            if not self._telemetry_lost[self._next_sample]:
                self.sample = self._next_sample
            self._next_sample += 1
        t_j = j * self.dt_s
        sampled_s = self.sample * self.dt_s if self.sample >= 0 else min(t_j - self.imp.telemetry_latency_s, 0.0)
        self.sampled_s = sampled_s  # when the sample was taken, s (the latency-aware law predicts from it)
        return self.sample, t_j - sampled_s

    def send(self, j: int, command) -> None:
        if not self._setpoint_lost[j]:
            self._sent.append((float(self._setpoint_arrival[j]), command))

    def command_at(self, t_s: float):
        """The setpoint the vehicle holds at t_s (and when it received it: command_received_s)."""
        while self._sent and self._sent[0][0] <= t_s + ARRIVAL_TOLERANCE_S:
            self.command_received_s, self.command = self._sent.pop(0)
        return self.command
