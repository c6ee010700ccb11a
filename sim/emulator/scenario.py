"""Where the emulator puts its vehicles for a scenario file.

The scenario format is :mod:`companion.scenario`'s, read by its one loader. Instance i is the
vehicle with id i, standing on the ground below its start (the start is where it will fly to),
as PX4 SITL instances stand at their spawn points.
"""

from __future__ import annotations

from pathlib import Path

from companion.scenario import load_scenario
from companion.structs import Vec3


def load_starts(path: str | Path) -> list[Vec3]:
    """Ground positions (local NED, shared frame) of instances 0..max(id); unused ids at 0."""
    vehicles = load_scenario(path).vehicles
    starts: list[Vec3] = [(0.0, 0.0, 0.0)] * (max(v.id for v in vehicles) + 1)
    for v in vehicles:
        starts[v.id] = (v.start[0], v.start[1], 0.0)
    return starts
