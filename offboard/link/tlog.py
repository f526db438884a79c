"""The tlog a connection writes: every frame both ways, time-stamped (pymavlink's tlog format:
8 bytes of big-endian microseconds, then the frame), flushed at least every TLOG_FLUSH_S so that a
crash of our process loses at most that much. A write that fails (a full disk: ENOSPC; EFBIG, EIO,
or a bug) stops the tlog and records why; it never takes the link down with it."""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

TLOG_FLUSH_S = 1.0  # a crash of our process loses at most this much of the tlog


@dataclass(frozen=True)
class LogFailure:
    """The tlog could not be written (a full disk): logging stopped there, the link goes on."""

    t_mono_s: float
    reason: str


def reason_of(exc: Exception) -> str:
    """One line for an exception (an OSError by its strerror)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror.lower()
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


class TlogFile:
    def __init__(self, clock: Callable[[], float]):
        self.clock = clock
        self.file: Any = None
        self.failure: LogFailure | None = None
        self._flushed_s = -math.inf

    def open(self, opener: Callable[[], Any]) -> None:
        try:
            self.file = opener()
        except OSError as exc:
            self.failure = LogFailure(self.clock(), reason_of(exc))

    def write(self, buf: bytes) -> None:
        if self.file is None:
            return
        try:
            self.file.write(struct.pack(">Q", int(time.time() * 1.0e6) & ~3) + buf)
            if self.clock() - self._flushed_s >= TLOG_FLUSH_S:
                self.flush()
        except Exception as exc:  # the tlog never takes the link down with it
            self._failed(exc)

    def flush(self) -> None:
        """Hand what is buffered to the OS (a crash of our process then loses none of it)."""
        if self.file is not None:
            try:
                self.file.flush()
            except Exception as exc:
                self._failed(exc)
            self._flushed_s = self.clock()

    def close(self) -> None:
        file, self.file = self.file, None
        if file is not None:
            try:
                file.close()
            except Exception:
                pass

    def _failed(self, exc: Exception) -> None:
        reason = reason_of(exc) if isinstance(exc, OSError) else f"{type(exc).__name__}: {reason_of(exc)}"
        self.failure = LogFailure(self.clock(), reason)
        self.close()
