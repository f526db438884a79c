"""A batch of in-process flights: many configs, one method, one array of records.

This is the seam between the closed loop (`sim.closed_loop.run`, the readable reference, and the
compiled kernel that reproduces it) and the studies built on many flights (`offboard campaign`):
a study builds a list of Configs, says how the link between the outer and the inner loop is
impaired, and gets one BatchRecord back, whichever engine flew it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from offboard.config import Config
from offboard.control.outer_loop import Method
from offboard.record import COLUMNS
from sim.closed_loop import run
from sim.link_impairment import LinkImpairment


@dataclass
class BatchRecord:
    """The records of n flights on one time grid (the outer period): values[i, k, j] is column j
    (offboard.record.COLUMNS) of flight i at row k; rows after a flight ended are NaN.
    rows_flown[i] counts the rows flight i has (its last one is the state that ended it when it
    diverged, as in sim.closed_loop)."""

    columns: tuple[str, ...]
    values: np.ndarray  # (n_flights, n_rows, n_columns), float64
    rows_flown: np.ndarray  # (n_flights,), int
    diverged: np.ndarray  # (n_flights,), bool
    diverged_at_s: np.ndarray  # (n_flights,), float: when it ended early (diverged or failsafe), else NaN
    reasons: list[str] = field(default_factory=list)  # why each flight ended early ("" if it did not)
    failsafe: np.ndarray | None = None  # (n_flights,), bool: ended by a link failsafe (LinkImpairment)
    engine: str = "reference"  # which engine flew it: "reference" or "kernel"

    def __len__(self) -> int:
        return int(self.values.shape[0])

    def column(self, name: str) -> np.ndarray:
        """(n_flights, n_rows) of one column."""
        return self.values[:, :, self.columns.index(name)]


Progress = Callable[[int, int], None]  # (flights done, flights in all)


def fly_batch_reference(
    cfgs: Sequence[Config],
    method: Method,
    impairments: Sequence[LinkImpairment] | None = None,
    progress: Progress | None = None,
) -> BatchRecord:
    """Fly each config with the readable reference loop, one after another (slow, exact)."""
    if impairments is not None and len(impairments) != len(cfgs):
        raise ValueError(f"{len(impairments)} impairments for {len(cfgs)} configs")
    n_rows = max((int(round(c.duration_s * c.rates.outer_hz)) + 1 for c in cfgs), default=0)
    values = np.full((len(cfgs), n_rows, len(COLUMNS)), np.nan)
    rows = np.zeros(len(cfgs), dtype=int)
    diverged = np.zeros(len(cfgs), dtype=bool)
    at = np.full(len(cfgs), np.nan)
    failsafe = np.zeros(len(cfgs), dtype=bool)
    reasons = []
    for i, cfg in enumerate(cfgs):
        result = run(cfg, method, impairment=None if impairments is None else impairments[i])
        arr = result.record.array()
        values[i, : len(arr)] = arr
        rows[i] = len(arr)
        diverged[i], failsafe[i] = result.diverged, result.failsafe
        at[i] = _nan_if_none(result.diverged_at_s)
        reasons.append(result.divergence_reason)
        if progress is not None:
            progress(i + 1, len(cfgs))
    return BatchRecord(COLUMNS, values, rows, diverged, at, reasons, failsafe)


def _nan_if_none(v: float | None) -> float:
    return float("nan") if v is None else float(v)


ENGINES = ("reference",)  # the compiled kernel (issue 10) adds "kernel" and "auto"


def fly_batch(
    cfgs: Sequence[Config],
    method: Method,
    impairments: Sequence[LinkImpairment] | None = None,
    progress: Progress | None = None,
    engine: str = "reference",
) -> BatchRecord:
    """Fly a batch with the named engine (ENGINES)."""
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}: one of {', '.join(ENGINES)}")
    return fly_batch_reference(cfgs, method, impairments, progress)
