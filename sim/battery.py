"""The simulated battery: a 4S LiPo drained by a current that rises with thrust."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Battery:
    """Voltage falls linearly with the charge used; current 0.5 A idle plus 2 A + 40 A x thrust^2
    while armed."""

    capacity_mah: float = 5000.0
    cells: int = 4
    consumed_mah: float = 0.0
    current_a: float = 0.5

    @property
    def remaining_pct(self) -> float:
        return max(0.0, 100.0 * (1.0 - self.consumed_mah / self.capacity_mah))

    @property
    def voltage_v(self) -> float:
        return self.cells * (3.5 + 0.7 * self.remaining_pct / 100.0)

    def update(self, thrust_norm: float, armed: bool, dt_s: float) -> None:
        self.current_a = 0.5 + (2.0 + 40.0 * thrust_norm * thrust_norm if armed else 0.0)
        self.consumed_mah += self.current_a * dt_s / 3.6
