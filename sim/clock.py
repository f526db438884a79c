"""Wall-clock pacing of simulated time, injected so that lockstep and real time share one loop.

Simulated time is the vehicle's own (whole control periods counted from boot); this module only
decides when the next period may run in wall-clock terms:

- `RealTimePacer(speed_up)`: period k runs when the wall clock reaches anchor + k * period / K.
  Falling behind by more than `max_lag_s` re-anchors instead of bursting to catch up (a real
  autopilot drops work rather than running its loops faster).
- Lockstep is not a pacer: the vehicle steps once per setpoint received, and falls back to a
  `RealTimePacer(1)` when no setpoint has arrived for `idle_s` of wall time, so that heartbeats,
  connection handling and failsafes keep working while the client is quiet.

The clock object is anything with `monotonic() -> float` seconds (tests pass a fake).
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def monotonic(self) -> float: ...


class WallClock:
    """The real monotonic clock."""

    def monotonic(self) -> float:
        return time.monotonic()


class RealTimePacer:
    """Maps simulated time onto wall time at `speed_up` x real time."""

    def __init__(self, clock: Clock, speed_up: float = 1.0, max_lag_s: float = 0.25):
        if not speed_up > 0:
            raise ValueError(f"speed-up must be > 0, got {speed_up}")
        self.clock = clock
        self.speed_up = speed_up
        self.max_lag_s = max_lag_s
        self._anchor_wall = 0.0
        self._anchor_sim = 0.0
        self.reanchors = 0

    def anchor(self, sim_t_s: float) -> None:
        """Simulated time sim_t_s is now."""
        self._anchor_wall = self.clock.monotonic()
        self._anchor_sim = sim_t_s

    def wall_time_of(self, sim_t_s: float) -> float:
        return self._anchor_wall + (sim_t_s - self._anchor_sim) / self.speed_up

    def due(self, next_sim_t_s: float) -> bool:
        """True when the period ending at next_sim_t_s may run now (re-anchoring when far behind)."""
        now = self.clock.monotonic()
        wall = self.wall_time_of(next_sim_t_s)
        if now - wall > self.max_lag_s:
            self.reanchors += 1
            self._anchor_wall = now - 1e-9
            self._anchor_sim = next_sim_t_s
            return True
        return now >= wall

    def seconds_until(self, next_sim_t_s: float) -> float:
        return max(0.0, self.wall_time_of(next_sim_t_s) - self.clock.monotonic())


class VehicleClock:
    """The vehicle's clock as its messages show it: simulated time (whole periods of period_us)
    plus `clock_offset_s`, running `clock_drift_ppm` fast (VehicleOptions; simulated time itself
    without them). `now_usec` is its reading for a TIMESYNC answer: in real time also the wall
    time since the last period was simulated (a real autopilot's clock is microseconds, not
    periods; answering a period's start would bias the offset a client learns by half a period)."""

    def __init__(self, options, period_us: int, wall: Clock):
        self.offset_s, self.drift_ppm = options.clock_offset_s, options.clock_drift_ppm
        self.realtime, self.speed_up = not options.lockstep, options.speed_up
        self.period_us, self.wall = period_us, wall
        self._stepped_at_s: float | None = None

    def stepped(self) -> None:
        """A period was just simulated."""
        self._stepped_at_s = self.wall.monotonic()

    def _of(self, sim_us: float) -> int:
        if self.offset_s == 0.0 and self.drift_ppm == 0.0:
            return int(sim_us)
        return int(round(self.offset_s * 1e6 + sim_us * (1.0 + self.drift_ppm * 1e-6)))

    def usec(self, steps: int) -> int:
        """The timestamp of period `steps` (what every stamped message carries), us."""
        if self.offset_s == 0.0 and self.drift_ppm == 0.0:
            return steps * self.period_us
        return self._of(steps * self.period_us)

    def now_usec(self, steps: int) -> int:
        since = 0.0
        if self.realtime and self._stepped_at_s is not None:
            since = min(max((self.wall.monotonic() - self._stepped_at_s) * self.speed_up * 1e6, 0.0), self.period_us)
        return self._of(steps * self.period_us + since)
