"""What a flight tells as it goes: timed events (shown on the display), the `info` of summary.json,
and the clock that both are measured on (times relative to the runner's start)."""

from __future__ import annotations

import signal
from collections.abc import Callable
from typing import Any, Protocol

from offboard.runner.outcome import Event


class Display(Protocol):
    """Progress for a person (offboard.records.flight_log.FlightDisplay)."""

    def event(self, ev: Event) -> None: ...

    def status(self, st: dict[str, Any]) -> None: ...


class Journal:
    def __init__(self, clock: Callable[[], float], display: Display | None = None):
        self.clock = clock
        self.display = display
        self.t0_s = clock()
        self.events: list[Event] = []
        self.info: dict[str, Any] = {}

    def rel(self, t_mono_s: float) -> float:
        """A monotonic time as seconds since the runner started."""
        return t_mono_s - self.t0_s

    def log(self, kind: str, text: str) -> None:
        ev = Event(self.rel(self.clock()), kind, text)
        self.events.append(ev)
        if self.display is not None:
            self.display.event(ev)

    def note(self, kind: str, text: str) -> None:
        """An event for the record only (the CLI prints the abort reason itself)."""
        self.events.append(Event(self.rel(self.clock()), kind, text))

    def status(self, st: dict[str, Any]) -> None:
        if self.display is not None:
            self.display.status(st)


class SignalWatch:
    """SIGINT / SIGTERM become a flag the phases check (a failsafe, not an exception mid-send);
    a second one while `urgent()` holds (handing over) interrupts the wait at once."""

    def __init__(self, urgent: Callable[[], bool]):
        self.urgent = urgent
        self.received: int | None = None
        self._old: dict[int, Any] = {}

    @property
    def name(self) -> str | None:
        return signal.Signals(self.received).name if self.received is not None else None

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._on_signal)
            except ValueError:  # not the main thread
                pass

    def restore(self) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        self._old.clear()

    def _on_signal(self, signum: int, _frame: object) -> None:
        if self.received is not None and self.urgent():
            raise KeyboardInterrupt  # a second Ctrl-C while handing over: stop waiting
        self.received = signum
