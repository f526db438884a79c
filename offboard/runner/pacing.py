"""When the next cycle runs. Real time: a fixed rate on monotonic deadlines (sleep on the socket,
spin the last fraction of a millisecond; after a stall it resynchronises and counts an overrun
rather than sending a burst). Lockstep, with a simulated vehicle that advances one period per
setpoint: as soon as a state newer than the last one used arrives. Both read the newest state."""

from __future__ import annotations

from collections.abc import Callable

from offboard.link.connection import LinkError
from offboard.link.link import Link
from offboard.link.telemetry import VehicleState
from offboard.runner.monitor import Tick
from offboard.runner.settings import Pacing, RunnerSettings
from offboard.runner.stream import Timing

SPIN_S = 0.0003  # real time: sleep on the socket until this close to the deadline, then spin
SPIN_MARGIN_S = 0.0001
LOCKSTEP_POLL_S = 0.005


def _tick(link: Link, now_s: float, fresh: bool, link_error: str | None = None) -> Tick:
    return Tick(now_s, link.telemetry.snapshot(), fresh, link.connection.vehicle, link.connection.dead, link_error)


class RealtimePacer:
    def __init__(self, link: Link, period_s: float, clock: Callable[[], float], timing: Timing):
        self.link = link
        self.period_s = period_s
        self.clock = clock
        self.timing = timing  # counts the overruns
        self._deadline_s = clock()

    def wait(self) -> Tick:
        try:
            self._deadline_s += self.period_s
            now = self.clock()
            if self._deadline_s < now - self.period_s:
                self.timing.overruns += 1
                self._deadline_s = now
            self._sleep_until(self._deadline_s)
        except LinkError as exc:
            return _tick(self.link, self.clock(), False, str(exc))
        return _tick(self.link, self.clock(), True)

    def _sleep_until(self, deadline_s: float) -> None:
        link = self.link
        while True:
            remaining = deadline_s - self.clock()
            if remaining <= 0:
                link.poll(0.0)
                return
            if remaining > SPIN_S + SPIN_MARGIN_S:
                link.poll(remaining - SPIN_S)
            else:
                link.poll(0.0)
                while self.clock() < deadline_s:  # the last few hundred microseconds: spin
                    pass


class LockstepPacer:
    """Waits up to max_age_s for a state newer than the last one returned (or a signal)."""

    def __init__(self, link: Link, max_age_s: float, clock: Callable[[], float], interrupted: Callable[[], bool]):
        self.link = link
        self.max_age_s = max_age_s
        self.clock = clock
        self.interrupted = interrupted
        self._last: VehicleState | None = None

    def wait(self) -> Tick:
        telemetry, last = self.link.telemetry, self._last
        try:
            fresh = self.link.wait_for(
                lambda: telemetry.is_newer_than(last) or self.interrupted(), self.max_age_s, step_s=LOCKSTEP_POLL_S
            )
        except LinkError as exc:
            return _tick(self.link, self.clock(), False, str(exc))
        tick = _tick(self.link, self.clock(), fresh)
        self._last = tick.state
        return tick


def make_pacer(
    settings: RunnerSettings, link: Link, clock: Callable[[], float], timing: Timing, interrupted: Callable[[], bool]
) -> RealtimePacer | LockstepPacer:
    if settings.pacing is Pacing.LOCKSTEP:
        return LockstepPacer(link, settings.telemetry_max_age_s, clock, interrupted)
    return RealtimePacer(link, 1.0 / settings.rate_hz, clock, timing)
