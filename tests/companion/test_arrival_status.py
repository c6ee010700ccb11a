"""A vehicle's status says ``arrived`` only while it is inside its arrival radius.

The compose fleet once reported ``arrived`` at 125.6 m from the target: the phase was set
when a vehicle flew through its target sphere and never taken back as it flew on.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from companion.bus import Keys
from companion.config import load_config
from companion.daemon import Daemon
from companion.link import FrameMap, OwnState
from companion.logs import RateLimited
from companion.schema import VehicleState

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"


class _Link:
    def __init__(self) -> None:
        self.own: OwnState | None = None
        self.mode, self.armed = "OFFBOARD", True

    async def set_setpoint(self, *_: np.ndarray) -> None:
        pass


class _Bus:
    def __init__(self, fleet: str) -> None:
        self.keys = Keys(fleet)
        self.states: list[VehicleState] = []
        self.bad = RateLimited(logging.getLogger("test.bus"), "bus_bad_payload")

    def put(self, key: str, payload: object) -> None:
        if isinstance(payload, VehicleState):
            self.states.append(payload)


async def test_arrived_only_inside_the_arrival_radius() -> None:
    d = Daemon(load_config(EXAMPLE, 0))
    link, bus = _Link(), _Bus(d.cfg.fleet.name)
    d.link, d.bus = link, bus  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    d.streaming, d.phase, d.t0_s = True, "flying", time.time() - 1.0
    target = np.asarray(d.cfg.target, dtype=float)
    radius_m = d.cfg.mission.arrival_radius_m
    north = np.array([1.0, 0.0, 0.0])
    # Through the target at speed and on: inside the sphere, just outside it, far past it, back.
    offsets_m = [-3.0 * radius_m, 0.5 * radius_m, 1.01 * radius_m, 30.0 * radius_m, 0.0]
    statuses = []
    for offset_m in offsets_m:
        link.own = OwnState(time.time(), target + offset_m * north, 8.0 * north)
        await d._tick()
        state = bus.states[-1]
        statuses.append(state.status)
        inside = np.linalg.norm(np.subtract(state.position_ned_m, state.target_ned_m)) <= radius_m
        assert (state.status == "arrived") == inside, (offset_m, state.status)
    assert statuses == ["flying", "arrived", "flying", "flying", "arrived"]
