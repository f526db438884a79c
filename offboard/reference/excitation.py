"""The excitation of `offboard identify --connect` (pure: standard library only, no I/O).

Near hover our position law holds the initial position; on top of its attitude and thrust command
the excitation adds, one channel at a time with rests between (the law alone), the inputs that
identify what a figure-eight cannot:

    roll step +A, -A; pitch step +A, -A      (attitude_step_deg for attitude_step_s)
    yaw step +Y, -Y                          (yaw_step_deg for yaw_step_s: a constant heading
                                              leaves yaw unidentified)
    roll chirp, pitch chirp                  (chirp_amplitude_deg, chirp_start_hz -> chirp_end_hz
                                              over chirp_s, an exponential sweep: equal time per
                                              octave, so the low band is not crowded out)
    thrust step +F, -F                       (thrust_step_fraction of the hover thrust for
                                              thrust_step_s: the thrust slope needs thrust that varies
                                              independently of the estimate)

The attitude offsets are ZYX Euler angles of body FRD relative to LOCAL_NED (what the fit compares);
the yaw offset turns the body about its own thrust axis (offboard.runner.excitation), so that it
does not push the vehicle sideways. Safety: once the vehicle is more than `stop_radius_m` from the
hover point the excitation stops for good and the law alone holds the position for the rest of the
phase (the bounds failsafe stays as it is); the segments completed before that are still fitted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


class Channel(str, Enum):
    ROLL = "roll"
    PITCH = "pitch"
    YAW = "yaw"
    THRUST = "thrust"


class Shape(str, Enum):
    STEP = "step"
    CHIRP = "chirp"


@dataclass(frozen=True)
class ExcitationSettings:
    """The [identify] table (offboard/config/schema.py SCHEMA), angles in rad."""

    rest_s: float
    attitude_step_rad: float
    attitude_step_s: float
    yaw_step_rad: float
    yaw_step_s: float
    chirp_amplitude_rad: float
    chirp_start_hz: float
    chirp_end_hz: float
    chirp_s: float
    thrust_step_fraction: float
    thrust_step_s: float
    stop_radius_m: float

    @staticmethod
    def from_table(t: dict) -> ExcitationSettings:
        """From the validated table; ValueError when it excites nothing (table_problem)."""
        problem = table_problem(t)
        if problem:
            raise ValueError(problem)
        return ExcitationSettings(
            t["rest_s"],
            math.radians(t["attitude_step_deg"]),
            t["attitude_step_s"],
            math.radians(t["yaw_step_deg"]),
            t["yaw_step_s"],
            math.radians(t["chirp_amplitude_deg"]),
            t["chirp_start_hz"],
            t["chirp_end_hz"],
            t["chirp_s"],
            t["thrust_step_fraction"],
            t["thrust_step_s"],
            t["stop_radius_m"],
        )


AMPLITUDE_KEYS = ("attitude_step_deg", "yaw_step_deg", "chirp_amplitude_deg", "thrust_step_fraction")
LENGTH_KEYS = ("rest_s", "attitude_step_s", "yaw_step_s", "chirp_s", "thrust_step_s", "stop_radius_m")


def table_problem(t: dict) -> str:
    """Why the [identify] table would excite nothing or not what it says ("" when it is fine):
    an amplitude or a length that is not positive (the config's ranges hold them; a table from
    elsewhere need not), a chirp whose band is inverted or empty (end <= start: its sweep runs
    down, or is a sine at one frequency), or one too short to complete one cycle (a bump, not an
    oscillation: chirp_cycles < 1)."""
    for key in (*AMPLITUDE_KEYS, *LENGTH_KEYS):
        if not t[key] > 0.0:  # NaN too
            return f"identify.{key} must be positive, got {t[key]:g}"
    f0, f1, length = t["chirp_start_hz"], t["chirp_end_hz"], t["chirp_s"]
    if not f0 > 0.0:
        return f"identify.chirp_start_hz must be positive, got {f0:g}"
    if not f1 > f0:
        return f"identify.chirp_end_hz ({f1:g}) must be above chirp_start_hz ({f0:g})"
    cycles = chirp_cycles(f0, f1, length)
    if not cycles >= 1.0:
        return (
            f"identify.chirp_s ({length:g} s) is too short for one period: the sweep from {f0:g} to {f1:g} Hz "
            f"completes {cycles:.2f} cycles in it (at least 1)"
        )
    return ""


def chirp_cycles(f0_hz: float, f1_hz: float, duration_s: float) -> float:
    """How many cycles the exponential sweep f0 -> f1 over duration_s completes: its phase at the
    end over 2 pi, (f1 - f0) T / ln(f1 / f0) (Segment.phase_rad)."""
    return (f1_hz - f0_hz) * duration_s / math.log(f1_hz / f0_hz)


@dataclass(frozen=True)
class Segment:
    """One excitation: a step of `amplitude` (rad, or a fraction of the hover thrust) held for
    `duration_s`, or a chirp of that amplitude from f0 to f1 Hz."""

    channel: Channel
    shape: Shape
    start_s: float
    duration_s: float
    amplitude: float
    f0_hz: float = 0.0
    f1_hz: float = 0.0

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def value(self, t_s: float) -> float:
        """The offset at time t_s (0 outside the segment)."""
        if not self.start_s <= t_s < self.end_s:
            return 0.0
        if self.shape is Shape.STEP:
            return self.amplitude
        return self.amplitude * math.sin(self.phase_rad(t_s))

    def phase_rad(self, t_s: float) -> float:
        """A chirp's phase: its frequency f0 exp(k tau), k = ln(f1 / f0) / duration, integrated."""
        k = math.log(self.f1_hz / self.f0_hz) / self.duration_s
        return 2.0 * math.pi * self.f0_hz * (math.exp(k * (t_s - self.start_s)) - 1.0) / k

    def describe(self) -> str:
        unit, scale = ("% hover", 100.0) if self.channel is Channel.THRUST else ("deg", 180.0 / math.pi)
        if self.shape is Shape.STEP:
            return f"{self.channel.value} step {scale * self.amplitude:+.1f} {unit} for {self.duration_s:g} s"
        return (
            f"{self.channel.value} chirp {scale * self.amplitude:.1f} {unit}, {self.f0_hz:g} to {self.f1_hz:g} Hz "
            f"over {self.duration_s:g} s"
        )


@dataclass(frozen=True)
class Offset:
    """What is added to the law's command: Euler angles (rad) and a fraction of the hover thrust."""

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    thrust_fraction: float = 0.0

    @property
    def is_zero(self) -> bool:
        return self.roll_rad == 0.0 and self.pitch_rad == 0.0 and self.yaw_rad == 0.0 and self.thrust_fraction == 0.0


def schedule(s: ExcitationSettings) -> tuple[Segment, ...]:
    """The segments in order, each followed by a rest of s.rest_s; the first after a rest."""
    plan: list[tuple[Channel, Shape, float, float]] = [
        (Channel.ROLL, Shape.STEP, s.attitude_step_s, s.attitude_step_rad),
        (Channel.ROLL, Shape.STEP, s.attitude_step_s, -s.attitude_step_rad),
        (Channel.PITCH, Shape.STEP, s.attitude_step_s, s.attitude_step_rad),
        (Channel.PITCH, Shape.STEP, s.attitude_step_s, -s.attitude_step_rad),
        (Channel.YAW, Shape.STEP, s.yaw_step_s, s.yaw_step_rad),
        (Channel.YAW, Shape.STEP, s.yaw_step_s, -s.yaw_step_rad),
        (Channel.ROLL, Shape.CHIRP, s.chirp_s, s.chirp_amplitude_rad),
        (Channel.PITCH, Shape.CHIRP, s.chirp_s, s.chirp_amplitude_rad),
        (Channel.THRUST, Shape.STEP, s.thrust_step_s, s.thrust_step_fraction),
        (Channel.THRUST, Shape.STEP, s.thrust_step_s, -s.thrust_step_fraction),
    ]
    out, t = [], s.rest_s
    for channel, shape, duration, amplitude in plan:
        f0, f1 = (s.chirp_start_hz, s.chirp_end_hz) if shape is Shape.CHIRP else (0.0, 0.0)
        out.append(Segment(channel, shape, t, duration, amplitude, f0, f1))
        t += duration + s.rest_s
    return tuple(out)


def total_duration_s(segments: tuple[Segment, ...], rest_s: float) -> float:
    """The excitation phase's length: the last segment and the rest after it."""
    return segments[-1].end_s + rest_s if segments else rest_s


def offset_of(segments: tuple[Segment, ...], t_s: float) -> Offset:
    """The sum of the segments' offsets at t_s (at most one is active)."""
    v = {c: 0.0 for c in Channel}
    for seg in segments:
        v[seg.channel] += seg.value(t_s)
    return Offset(v[Channel.ROLL], v[Channel.PITCH], v[Channel.YAW], v[Channel.THRUST])


def channel_windows(
    segments: tuple[Segment, ...], rest_s: float, stopped_at_s: float | None = None
) -> dict[Channel, tuple[float, float]]:
    """Per channel, the span from its first segment's start to the rest after its last completed
    one (phase time, s); a channel with no segment completed before `stopped_at_s` has none."""
    out: dict[Channel, tuple[float, float]] = {}
    for seg in segments:
        if stopped_at_s is not None and seg.end_s > stopped_at_s:
            continue
        lo, _ = out.get(seg.channel, (seg.start_s, seg.end_s))
        out[seg.channel] = (lo, seg.end_s + rest_s)
    return out


class ExcitationRun:
    """The schedule as it is flown: the offset each cycle, progress notes, the radius stop."""

    def __init__(self, settings: ExcitationSettings):
        self.settings = settings
        self.segments = schedule(settings)
        self.duration_s = total_duration_s(self.segments, settings.rest_s)
        self.stopped_at_s: float | None = None
        self.stop_reason = ""
        self._announced = -1

    def step(self, t_s: float, distance_m: float) -> tuple[Offset, list[str]]:
        """The offset at phase time t_s with the vehicle `distance_m` from the hover point, and
        the lines to log (a segment begins, the excitation stops)."""
        notes: list[str] = []
        if self.stopped_at_s is None and distance_m > self.settings.stop_radius_m:
            self.stopped_at_s = t_s
            self.stop_reason = (
                f"{distance_m:.2f} m from the hover point (stop_radius_m {self.settings.stop_radius_m:g})"
            )
            notes.append(f"excitation stopped at {t_s:.1f} s: {self.stop_reason}; the law alone holds the position")
        if self.stopped_at_s is not None:
            return Offset(), notes
        for i, seg in enumerate(self.segments):
            if i > self._announced and seg.start_s <= t_s:
                self._announced = i
                notes.append(f"excitation {i + 1}/{len(self.segments)}: {seg.describe()}")
        return offset_of(self.segments, t_s), notes

    def windows(self) -> dict[Channel, tuple[float, float]]:
        """The completed channels' fit windows (phase time)."""
        return channel_windows(self.segments, self.settings.rest_s, self.stopped_at_s)
