"""Progress shown on stderr for long work: a live bar on a terminal, one line per task otherwise
(so that logs and CI output stay readable)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """`with Progress(label) as bar: ... bar.update(fraction) ... bar.done(note)`."""

    def __init__(self, label: str, stream: TextIO | None = None):
        self.label = label
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._t0 = time.monotonic()
        self._last = -1.0

    def __enter__(self) -> Progress:
        return self

    def update(self, fraction: float) -> None:
        if not self.tty or fraction - self._last < 0.02:
            return
        self._last = fraction
        n = int(30 * fraction)
        self.stream.write(f"\r{self.label} [{'#' * n}{'.' * (30 - n)}] {100 * fraction:3.0f}%")
        self.stream.flush()

    def done(self, note: str = "") -> None:
        self.stream.write(("\r" if self.tty else "") + f"{self.label}: done {note}".rstrip() + " " * 20 + "\n")
        self.stream.flush()

    def __exit__(self, *exc: object) -> None:
        if exc[0] is not None and self.tty:
            self.stream.write("\n")
