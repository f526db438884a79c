"""The vehicle's MAVLink signing timestamp, kept across restarts.

The MAVLink signing spec asks a system to store its signing timestamp persistently and to start
from it (or from a real-time clock, whichever is later) so that signed frames captured before a
restart cannot be played back to it. The vehicle's own timestamp is never behind the newest one it
accepted (pymavlink raises it to every accepted frame's), so "older than the stored timestamp" is
"older than anything accepted before the restart".

The file holds one decimal integer (10 us units since 2015-01-01); it is replaced atomically
(write a temporary file, rename), so a crash leaves the old value or the new one, never half.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

# seconds from the Unix epoch to 2015-01-01, the origin of MAVLink signing timestamps
SIGNING_EPOCH_S = 1420070400
SIGNING_TICKS_PER_S = 100_000  # the signing timestamp counts 10 us
SAVE_PERIOD_S = 1.0  # at most this much wall time between saves while frames are accepted


def wall_clock_timestamp(now_s: float | None = None) -> int:
    """The signing timestamp of the wall clock (10 us units since 2015-01-01)."""
    t = time.time() if now_s is None else now_s
    return int(max(0.0, t - SIGNING_EPOCH_S) * SIGNING_TICKS_PER_S)


def load_timestamp(path: Path) -> int:
    """The stored timestamp; 0 when the file does not exist yet. ValueError for a file that is not
    one non-negative integer (the caller turns it into a one-line error naming the file)."""
    try:
        text = path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        return 0
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read it: {exc}") from None
    if not text.isdigit() or len(text) > 20:
        raise ValueError("is not a signing timestamp (one non-negative integer)")
    return int(text)


def save_timestamp(path: Path, timestamp: int) -> bool:
    """Store the timestamp atomically; False (and nothing raised) when the disk refuses it."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)  # a new path: its directories made at the first save
        with open(tmp, "w", encoding="ascii") as fh:
            fh.write(f"{int(timestamp)}\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError:
        return False
    return True


class SigningStateFile:
    """Where one vehicle keeps its signing timestamp (path None: nowhere, the wall clock alone)."""

    def __init__(self, path: Path | None):
        self.path = path
        self._saved_mono_s = -float("inf")

    def start_timestamp(self) -> int:
        """The timestamp to start from: the wall clock's or one past the stored one, the later."""
        stored = -1 if self.path is None else load_timestamp(self.path)
        return max(wall_clock_timestamp(), stored + 1)

    def save(self, timestamp: int, force: bool = True) -> bool:
        """Store it (unless force is False and the last save is under SAVE_PERIOD_S old); False
        when the disk refused."""
        if self.path is None:
            return True
        now = time.monotonic()
        if not force and now - self._saved_mono_s < SAVE_PERIOD_S:
            return True
        self._saved_mono_s = now
        return save_timestamp(self.path, timestamp)
