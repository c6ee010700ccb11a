"""Two daemons of one formation on a simulated clock, each publishing its plan row ahead: after
the first lead they never compute each other's rows, and they agree on every common
acceleration (the decision says which snapshot it was decided on)."""

from __future__ import annotations

import time

import msgspec
import numpy as np

from companion.config import load_config
from companion.daemon import Daemon
from companion.fleetview import FleetView
from companion.link import FrameMap, OwnState
from companion.plans import Combinations
from companion.schema import SCHEMA_VERSION, DecisionMsg, ObstacleTrack, VehicleState
from tests.companion.test_safety import EXAMPLE, FakeBus, FakeLink

PERIOD_S = 0.05


class Clock:
    def __init__(self) -> None:
        self.now_s = 1_800_000_000.0

    def __call__(self) -> float:
        return self.now_s


def member(vehicle: int, combinations: Combinations | None = None,
           views: dict[bytes, FleetView] | None = None) -> tuple[Daemon, FakeLink, FakeBus]:
    d = Daemon(load_config(EXAMPLE, vehicle), combinations, views)
    link, bus = FakeLink(), FakeBus(d.cfg.fleet.name)
    d.link, d.bus = link, bus  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    d.streaming, d.phase, d.t0_s = True, "flying", 0.0
    return d, link, bus


async def fly(monkeypatch, combinations: Combinations | None = None,
              views: dict[bytes, FleetView] | None = None, late_s: float = 0.0
              ) -> list[DecisionMsg]:
    """30 ticks of the two members; their decisions as published. ``late_s``: member 1's
    ticks run that long after their slot (the last daemons of a busy process)."""
    clock = Clock()
    monkeypatch.setattr("companion.daemon.time.time", clock)
    daemons = [member(0, combinations, views), member(1, combinations, views)]
    position = {0: np.array([0.0, 0.0, -10.0]), 1: np.array([0.0, 10.0, -10.0])}
    velocity = np.array([6.0, 0.0, 0.0])
    decisions: list[DecisionMsg] = []
    for k in range(30):
        clock.now_s = 1_800_000_000.0 + k * PERIOD_S + 0.5 * PERIOD_S  # mid-slot ticks
        obstacle = ObstacleTrack(SCHEMA_VERSION, "o", clock.now_s - 0.02,
                                 (40.0 - 5.0 * k * PERIOD_S, 5.0, -10.0), (-5.0, 0.0, 0.0), 3.0, "t")
        slot = clock.now_s
        for d, link, bus in daemons:
            vid = d.cfg.vehicle_id
            clock.now_s = slot + late_s * vid
            link.own = OwnState(clock.now_s - 0.01, position[vid] + velocity * k * PERIOD_S, velocity)
            d._on_obstacle(bus.keys.obstacle("o"), obstacle)
            bus.put_log.clear()
            await d._tick(slot)
        for _d, _, bus in daemons:  # the bus: every state reaches every member
            for key, payload in bus.put_log:
                if isinstance(payload, VehicleState):
                    for other, _, _ in daemons:
                        other._on_state(key, payload)
                elif isinstance(payload, DecisionMsg):
                    decisions.append(payload)
    return decisions


async def test_members_share_rows_ahead_and_agree_on_every_snapshot(monkeypatch) -> None:
    decisions = await fly(monkeypatch)
    flying = [m for m in decisions if m.basis == "formation"]
    assert len(flying) >= 50  # the first ticks wait for the snapshot to fill
    late = [m for m in flying if m.snapshot_t_s > flying[0].snapshot_t_s + 2 * PERIOD_S]
    assert late and all(m.rows_recomputed == 0 for m in late)  # the rows came from the bus
    by_snapshot: dict[float, set[tuple[float, ...]]] = {}
    for m in flying:
        by_snapshot.setdefault(round(m.snapshot_t_s, 3), set()).add(tuple(m.common_accel_ned_mps2))
    assert all(len(accels) == 1 for accels in by_snapshot.values())
    assert all(m.group_size == 2 for m in flying)


async def test_a_member_ticking_late_still_decides_on_its_slots_snapshot(monkeypatch) -> None:
    """Member 1 ticks 30 ms after each slot (more than half a period): it decides on the
    slot's snapshot, as member 0 does, and plans its row for the next slot, so nobody
    recomputes it."""
    decisions = await fly(monkeypatch, late_s=0.03)
    flying = [m for m in decisions if m.basis == "formation"]
    assert len(flying) >= 50
    late = [m for m in flying if m.snapshot_t_s > flying[0].snapshot_t_s + 2 * PERIOD_S]
    assert late and all(m.rows_recomputed == 0 for m in late)
    by_snapshot: dict[float, set[int]] = {}
    for m in flying:
        by_snapshot.setdefault(round(m.snapshot_t_s, 3), set()).add(m.id)
    assert sum(ids == {0, 1} for ids in by_snapshot.values()) >= len(by_snapshot) - 2


async def test_members_of_one_process_share_the_combination_and_decide_the_same(monkeypatch) -> None:
    """With one Combinations for both (two daemons of one process), the second member of each
    snapshot takes the first's combination, and every decision is what it was unshared."""
    alone = await fly(monkeypatch)
    combinations = Combinations()
    shared = await fly(monkeypatch, combinations)
    flying = sum(m.basis == "formation" for m in shared)
    assert flying >= 50 and combinations.hits + combinations.misses == flying
    assert combinations.hits >= flying // 2 - 2  # at most the first snapshots differ
    assert [(m.id, m.accel_ned_mps2, m.common_accel_ned_mps2, m.basis) for m in shared] == \
        [(m.id, m.accel_ned_mps2, m.common_accel_ned_mps2, m.basis) for m in alone]


async def test_members_of_one_process_share_one_view_and_decide_the_same(monkeypatch) -> None:
    """With one fleet view for both (two daemons of one formation in one process), each state
    is kept once and each snapshot built once, and every decision on a snapshot is what it was
    with a view each. (Flying alone, before the snapshot fills, a member decides on its mate's
    newest state: with one view that is the state the mate published this tick, a little newer
    than the one the bus would bring; so only the formation's decisions are compared.)"""
    alone = await fly(monkeypatch, Combinations())
    views: dict[bytes, FleetView] = {}
    shared = await fly(monkeypatch, Combinations(), views)
    assert len(views) == 1
    view = next(iter(views.values()))
    assert sorted(vid for _, vid in view.vehicles) == [0, 1]

    def formation(ms: list[DecisionMsg]) -> list[tuple]:
        return [(m.id, m.snapshot_t_s, m.accel_ned_mps2, m.common_accel_ned_mps2, m.group_size,
                 m.rows_recomputed) for m in ms if m.basis == "formation"]
    assert len(formation(shared)) >= 50
    assert formation(shared) == formation(alone)


def test_a_sample_offered_to_each_daemon_of_a_view_is_checked_and_told_once(monkeypatch) -> None:
    """The daemons of a shared view are each handed every sample; the first takes it (the
    gate, the formation check and its log), the others skip it. A refused sample is taken by
    none, so each daemon refuses it again and counts it."""
    views: dict[bytes, FleetView] = {}
    (a, _, bus), (b, _, bus_b) = member(0, None, views), member(1, None, views)
    assert a.view is b.view
    gated: list[object] = []
    check = a.view.plausible.check
    monkeypatch.setattr(a.view.plausible, "check", lambda *args: gated.append(args) or check(*args))
    now = time.time()
    stranger = VehicleState(SCHEMA_VERSION, 2, now - 0.01, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0),
                            (0.0, 0.0, 0.0), (0.0, 0.0, -10.0), 2, "OFFBOARD", True, 0, "flying",
                            "not-ours")
    for d in (a, b):
        d._on_state(bus.keys.state(2), stranger)
    assert len(gated) == 1 and a.not_member.count + b.not_member.count == 1
    assert a.view.taken is stranger
    late = msgspec.structs.replace(stranger, t_meas_s=now + 60.0)  # from the future: refused
    for d in (a, b):
        d._on_state(bus.keys.state(2), late)
    assert a.view.refused == 2 and bus.bad.count == bus_b.bad.count == 1 and a.view.taken is stranger
