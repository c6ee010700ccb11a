"""A daemon acting on operator commands (fake link and bus, real Daemon): the answer on its
own ack key, hold at the position of the effective tick (still deciding with avoidance),
resume, and abort: offboard stopped and never restarted by the daemon."""

from __future__ import annotations

import asyncio
import logging
import time
from pathlib import Path

import numpy as np
import pytest

from companion.bus import Keys
from companion.config import load_config
from companion.daemon import Daemon
from companion.link import FrameMap, OwnState
from companion.logs import RateLimited
from companion.schema import SCHEMA_VERSION, CommandAck, MissionCommand, VehicleState

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"


class _Link:
    def __init__(self) -> None:
        self.own: OwnState | None = None
        self.mode, self.armed = "OFFBOARD", True
        self.setpoints = 0
        self.calls: list[str] = []

    async def set_setpoint(self, *_: np.ndarray) -> None:
        self.setpoints += 1

    async def stop_offboard(self) -> None:
        self.calls.append("stop_offboard")
        self.mode = "HOLD"

    async def start_offboard(self, attempts: int = 5) -> None:
        self.calls.append("start_offboard")


class _Bus:
    def __init__(self, fleet: str) -> None:
        self.keys = Keys(fleet)
        self.puts: list[tuple[str, object]] = []
        self.bad = RateLimited(logging.getLogger("test.bus"), "bus_bad_payload")

    def put(self, key: str, payload: object) -> None:
        self.puts.append((key, payload))

    def last(self, kind: type) -> object:
        return next(p for _, p in reversed(self.puts) if isinstance(p, kind))


def _flying() -> tuple[Daemon, _Link, _Bus]:
    d = Daemon(load_config(EXAMPLE, 0))
    link, bus = _Link(), _Bus(d.cfg.fleet.name)
    d.link, d.bus = link, bus  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    d.streaming, d.phase, d.t0_s = True, "flying", time.time() - 1.0
    return d, link, bus


async def _tick_at(d: Daemon, link: _Link, pos: tuple[float, float, float]) -> None:
    link.own = OwnState(time.time(), np.array(pos), np.array([2.0, 0.0, 0.0]))
    await d._tick()


def _command(seq: int, action: str) -> MissionCommand:
    now = time.time()
    return MissionCommand(SCHEMA_VERSION, seq, action, now, (), now)  # type: ignore[arg-type]


async def test_hold_answers_on_the_ack_key_and_holds_at_the_stopping_point_the_tick_found() -> None:
    d, link, bus = _flying()
    d._on_command(bus.keys.command, _command(5, "hold"))
    key, ack = bus.puts[-1]
    assert key == bus.keys.ack(0) and isinstance(ack, CommandAck)
    assert (ack.id, ack.seq, ack.accepted, ack.status) == (0, 5, True, "flying")
    await _tick_at(d, link, (3.0, 1.0, -10.0))
    state = bus.last(VehicleState)
    # 2 m/s north braking at accel_max: v^2 / (2 a) = 4 / 6 m past where the tick found it.
    brake_n_mps2 = d.cfg.limits.accel_max[0]
    assert state.status == "holding"
    assert state.target_ned_m == pytest.approx((3.0 + 4.0 / (2 * brake_n_mps2), 1.0, -10.0))
    assert link.setpoints == 1  # still in offboard, still deciding
    d._on_command(bus.keys.command, _command(6, "resume"))
    await _tick_at(d, link, (3.5, 1.0, -10.0))
    assert bus.last(VehicleState).status == "flying"
    assert bus.last(VehicleState).target_ned_m == tuple(d.cfg.target)


async def test_abort_stops_offboard_and_the_daemon_never_restarts_it() -> None:
    d, link, bus = _flying()
    d._on_command(bus.keys.command, _command(1, "abort"))
    for _ in range(3):
        await _tick_at(d, link, (3.0, 1.0, -10.0))
        d._retry_at_s = 0.0  # a retry would be due at once
        await asyncio.sleep(0)  # and a retry task would run here
    assert link.calls == ["stop_offboard"] and link.setpoints == 0
    assert bus.last(VehicleState).status == "aborted" and not d.streaming
    d._on_command(bus.keys.command, _command(1, "abort"))  # a replay of it
    assert not bus.last(CommandAck).accepted and "duplicate" in bus.last(CommandAck).reason
