"""The daemon's safety rules, tick by tick, against a fake vehicle link and a fake bus."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np

from companion.bus import Keys
from companion.config import load_config
from companion.daemon import Daemon
from companion.link import FrameMap, OwnState
from companion.schema import DecisionMsg, ObstacleTrack, SCHEMA_VERSION, VehicleState

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"


class FakeLink:
    def __init__(self) -> None:
        self.own: OwnState | None = None
        self.sent: list[np.ndarray] = []
        self.stops = 0
        self.starts = 0
        self.mode = "OFFBOARD"
        self.armed = True

    async def set_acceleration(self, accel_ned_mps2: np.ndarray) -> None:
        self.sent.append(np.array(accel_ned_mps2))

    async def stop_offboard(self) -> None:
        self.stops += 1

    async def start_offboard(self, attempts: int = 1) -> None:
        self.starts += 1


class FakeBus:
    def __init__(self, fleet: str) -> None:
        self.keys = Keys(fleet)
        self.put_log: list[tuple[str, object]] = []

    def put(self, key: str, payload: object) -> None:
        self.put_log.append((key, payload))


def daemon() -> tuple[Daemon, FakeLink, FakeBus]:
    d = Daemon(load_config(EXAMPLE, 0))
    link, bus = FakeLink(), FakeBus(d.cfg.fleet.name)
    d.link, d.bus = link, bus  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    d.streaming, d.phase, d.t0_s = True, "flying", time.time() - 1.0
    return d, link, bus


def fresh(link: FakeLink, velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    link.own = OwnState(time.time(), np.array([0.0, 0.0, -10.0]), np.array(velocity))


async def test_no_own_telemetry_stops_streaming_then_resumes() -> None:
    d, link, bus = daemon()
    fresh(link)
    link.own = OwnState(time.time() - 2.0, link.own.position_ned_m, link.own.velocity_ned_mps)
    await d._tick()
    assert link.stops == 1 and not d.streaming and d.telemetry_lost
    assert not link.sent  # nothing streamed on stale data: PX4's offboard-loss failsafe acts
    await d._tick()
    assert link.stops == 1  # said once, not every tick
    fresh(link)
    await d._tick()
    assert not d.telemetry_lost
    await asyncio.sleep(0)  # the offboard restart task runs
    assert link.starts == 1 and d.streaming
    await d._tick()
    assert len(link.sent) == 1  # streaming the decision again


async def test_every_tick_streams_the_decision_and_publishes_state_and_decision() -> None:
    d, link, bus = daemon()
    fresh(link, (2.0, 0.0, 0.0))
    await d._tick()
    assert len(link.sent) == 1
    kinds = [type(p) for _, p in bus.put_log]
    assert VehicleState in kinds and DecisionMsg in kinds
    decision = next(p for _, p in bus.put_log if isinstance(p, DecisionMsg))
    np.testing.assert_allclose(decision.accel_ned_mps2, link.sent[0])
    assert decision.latency_s >= 0.0 and decision.compute_s > 0.0


async def test_no_feasible_acceleration_flies_the_least_bad_one_flagged() -> None:
    d, link, bus = daemon()
    fresh(link, (8.0, 0.0, 0.0))
    now = time.time()
    # A wall of obstacles right ahead, closing: nothing in A_u leaves every cone in one tick.
    for k, (e, dn) in enumerate([(e, dn) for e in (-6.0, 0.0, 6.0) for dn in (-6.0, 0.0, 6.0)]):
        d.view.add_obstacle(ObstacleTrack(SCHEMA_VERSION, f"w{k}", now, (12.0, e, -10.0 + dn),
                                          (-2.0, 0.0, 0.0), 4.0, "test"), now)
    await d._tick()
    decision = next(p for _, p in bus.put_log if isinstance(p, DecisionMsg))
    assert not decision.feasible and decision.candidates_feasible == 0
    assert len(link.sent) == 1  # still commands something: the latest collision, braking
    assert link.sent[0][0] < 0.0
