"""The flight's records as it flies, and what happens when they cannot be written.

Every cycle's record goes to the sink (offboard.records.flight_log.FlightCsv: flight.csv, flushed at least
once a second of flight or of wall time, the tlog flushed with it) so that a crash of our process
loses at most the last second. A write that fails with an OSError (ENOSPC: a full disk; EFBIG; EIO)
stops that file's logging, not the flight: one event line (`logging stopped: ...`), and the loss in
`info["logging_lost"]` (the summary's `logging_lost`). Anything else a sink raises is a bug: it
propagates, and the runner commands the safe action (Fault.INTERNAL_ERROR).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from offboard.link.tlog import LogFailure
from offboard.runner.cycle import CycleRecord
from offboard.runner.journal import Journal

TLOG_NAME, CSV_NAME = "flight.tlog", "flight.csv"


class RecordSink(Protocol):
    """Where the cycle records go as they are made (offboard.records.flight_log.FlightCsv)."""

    def write(self, record: CycleRecord, scenario_t0_s: float | None) -> bool:
        """Write one record (`t` from the scenario's start; NaN before it); True when it flushed."""
        ...

    def restart(self) -> None:
        """The flight clock restarted: the records so far are void."""

    def close(self) -> None: ...


@dataclass(frozen=True)
class LoggingLost:
    file: str
    t_s: float  # since the runner started
    reason: str


class TlogWriter(Protocol):
    """The connection's tlog (offboard.link.connection.Connection)."""

    @property
    def tlog_failure(self) -> LogFailure | None: ...

    def flush_tlog(self) -> None: ...


class Recording:
    """The sink and the tlog, each stopped for good at its first failed write; the tlog's failure
    is logged at the next record kept, or at the end."""

    def __init__(self, sink: RecordSink | None, journal: Journal, tlog: TlogWriter | None = None):
        self.sink = sink
        self.journal = journal
        self.tlog = tlog
        self.lost: list[LoggingLost] = []
        self.rows: list[CycleRecord] = []  # the flight's records, kept for its result
        self._tlog_seen = False

    def keep(self, scenario_t0_s: float | None, record: CycleRecord) -> None:
        """The cycle's record (`t` from scenario_t0_s, the scenario's start in flight time)."""
        self.rows.append(record)
        if self.sink is not None:
            try:
                if self.sink.write(record, scenario_t0_s) and self.tlog is not None:
                    self.tlog.flush_tlog()
            except OSError as exc:
                self._sink_failed(exc)
        self.check_tlog()

    def clear(self) -> None:
        """The flight clock restarted: the records so far are void."""
        self.rows.clear()
        if self.sink is None:
            return
        try:
            self.sink.restart()
        except OSError as exc:
            self._sink_failed(exc)

    def check_tlog(self) -> None:
        """The connection's tlog failure, logged once when first seen."""
        failure = None if self.tlog is None else self.tlog.tlog_failure
        if failure is not None and not self._tlog_seen:
            self._tlog_seen = True
            self._lose(TLOG_NAME, failure.t_mono_s, failure.reason)

    def close(self) -> None:
        """The flight is over: the sink closed, a tlog failure logged."""
        if self.sink is not None:
            try:
                self.sink.close()
            except OSError as exc:
                self._sink_failed(exc)
        self.check_tlog()

    def _sink_failed(self, exc: OSError) -> None:
        sink, self.sink = self.sink, None
        try:
            if sink is not None:
                sink.close()
        except OSError:
            pass
        self._lose(CSV_NAME, self.journal.clock(), _reason(exc))

    def _lose(self, name: str, t_mono_s: float, reason: str) -> None:
        lost = LoggingLost(name, self.journal.rel(t_mono_s), reason)
        self.lost.append(lost)
        self.journal.info["logging_lost"] = [vars(x) for x in self.lost]
        self.journal.log("logging", f"logging stopped: {name}: {reason} at t = {lost.t_s:.3f} s; the flight goes on")


def _reason(exc: OSError) -> str:
    return exc.strerror.lower() if exc.strerror else (str(exc) or type(exc).__name__)
