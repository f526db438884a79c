"""The columnar flight record: one row per control period, written as CSV.

Column names carry frame and unit: positions ENU m, angles rad (ZYX roll/pitch/yaw of body FLU in
ENU), thrust N, torques N m. U2..U4 are the torques the inner loop applied last (in the simulation;
a real autopilot does not report them). The adaptive estimates: eta_p (m/s^2), d_hat_p (m/s^2),
eta_a (N m), tau_hat (N m).
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from pathlib import Path

import numpy as np

COLUMNS = (
    "t",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "x_d",
    "y_d",
    "z_d",
    "roll",
    "pitch",
    "psi",
    "psi_d",
    "U1",
    "U2",
    "U3",
    "U4",
    "eta_p_x",
    "eta_p_y",
    "eta_p_z",
    "d_hat_p_x",
    "d_hat_p_y",
    "d_hat_p_z",
    "eta_a_x",
    "eta_a_y",
    "eta_a_z",
    "tau_hat_x",
    "tau_hat_y",
    "tau_hat_z",
    "tilt_limited",
)


class Record:
    """Rows appended as tuples; `column(name)` gives a numpy array."""

    def __init__(self, columns: Iterable[str] = COLUMNS):
        self.columns = tuple(columns)
        self._index = {c: i for i, c in enumerate(self.columns)}
        self.rows: list[tuple[float, ...]] = []
        self._array: np.ndarray | None = None

    def append(self, row: tuple[float, ...]) -> None:
        self.rows.append(row)
        self._array = None

    def __len__(self) -> int:
        return len(self.rows)

    def array(self) -> np.ndarray:
        if self._array is None:
            self._array = np.array(self.rows, dtype=float).reshape(-1, len(self.columns))
        return self._array

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, self._index[name]]

    def has(self, name: str) -> bool:
        return name in self._index

    def write_csv(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            for row in self.rows:
                w.writerow([f"{v:.9g}" for v in row])

    @classmethod
    def read_csv(cls, path: str | Path) -> Record:
        with open(path, newline="") as fh:
            r = csv.reader(fh)
            header = next(r)
            rec = cls(header)
            for row in r:
                rec.append(tuple(float(v) for v in row))
        return rec
