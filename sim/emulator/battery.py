"""A simple battery: drain proportional to thrust, voltage from charge (no I/O).

Enough for BATTERY_STATUS / SYS_STATUS to move like PX4's estimator output;
it does not model sag under load or temperature.
"""

from __future__ import annotations

from dataclasses import dataclass

CELL_FULL_V = 4.2
CELL_EMPTY_V = 3.5


@dataclass
class Battery:
    cells: int = 4
    capacity_mah: float = 5000.0
    hover_current_a: float = 12.0
    idle_current_a: float = 0.3
    consumed_mah: float = 0.0
    current_a: float = 0.0

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        return self.cells * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * self.remaining)

    def drain(self, thrust_ratio: float, dt_s: float) -> None:
        """thrust_ratio: 0 motors off, 1 hover."""
        self.current_a = self.idle_current_a + self.hover_current_a * max(thrust_ratio, 0.0)
        self.consumed_mah += self.current_a * dt_s / 3.6
