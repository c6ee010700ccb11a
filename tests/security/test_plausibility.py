"""Defence in depth behind the access control: teleporting states and tracks are refused and
counted, and only the first mission go counts."""

from __future__ import annotations

import logging
import time
from collections import Counter
from pathlib import Path

import numpy as np

from companion.bus import Keys
from companion.config import load_config
from companion.daemon import MAX_GO_AHEAD_S, Daemon
from companion.fleetview import FleetView
from companion.logs import RateLimited
from companion.monitor.codec import BadSample
from companion.monitor.model import FleetModel
from companion.monitor.record import Recorder, read_recording
from companion.plausibility import SLACK_M, Plausibility
from companion.schema import SCHEMA_VERSION, MissionGo, ObstacleTrack, VehicleState, encode

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"
DT_S = 0.05


def _state(vid: int, t: float, north: float, v_north: float = 5.0) -> VehicleState:
    return VehicleState(SCHEMA_VERSION, vid, t, (north, 10.0 * vid, -10.0), (v_north, 0.0, 0.0),
                        (0.0, 0.0, 0.0), (100.0, 0.0, -10.0), vid, "OFFBOARD", True, 0, "flying")


def _track(t: float, north: float) -> ObstacleTrack:
    return ObstacleTrack(SCHEMA_VERSION, "o1", t, (north, 0.0, -10.0), (10.0, 0.0, 0.0), 1.0, "t")


def test_a_real_accelerating_trajectory_in_any_order_is_accepted():
    gate = Plausibility(10.0, (3.0, 3.0, 3.0))
    t = 100.0 + np.arange(0.0, 4.0, DT_S)
    v = 3.0 * (t - t[0])  # 3 m/s² from rest to 12 m/s (within 2.5 x v_max)
    north = 1.5 * (t - t[0]) ** 2
    order = np.arange(t.size).reshape(-1, 4)[:, ::-1].ravel()  # every 4 arrive reversed
    refused = [gate.check(_state(1, t[i], north[i], v[i])) for i in order]
    assert [r for r in refused if r] == [] and gate.refused == 0


def test_a_member_overshooting_to_twice_its_speed_limit_is_still_accepted():
    """A loaded companion late with its setpoints lets its vehicle overshoot; refused, that
    vehicle would be avoided where it was last accepted, not where it is."""
    gate = Plausibility(6.0, (3.0, 3.0, 3.0))
    t = 100.0 + np.arange(0.0, 2.0, DT_S)
    v = np.minimum(6.0 + 6.0 * (t - t[0]), 12.0)  # 6 -> 12 m/s at 6 m/s²: 2 x v_max
    north = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * DT_S)])
    assert [gate.check(_state(1, ti, ni, vi)) for ti, ni, vi in zip(t, north, v)] == [None] * t.size


def test_a_forged_state_between_real_ones_is_refused_and_counted():
    gate = Plausibility(10.0, (3.0, 3.0, 3.0))
    for k in range(10):
        t = 100.0 + k * DT_S
        assert gate.check(_state(1, t, 5.0 * t)) is None
        why = gate.check(_state(1, t + 0.01, 5.0 * t + 3.0))  # 3 m ahead of where it is
        assert why is not None and why.startswith("implausible")
    assert gate.refused == 10


def test_too_fast_is_refused_and_a_real_jump_is_accepted_again_within_a_second():
    gate = Plausibility(10.0, (3.0, 3.0, 3.0))
    assert gate.check(_state(1, 100.0, 0.0, v_north=0.0)) is None
    assert "speed" in gate.check(_state(1, 100.05, 0.0, v_north=26.0))
    jumped = [gate.check(_state(1, 100.0 + k * DT_S, SLACK_M + 2.0, v_north=0.0)) is None
              for k in range(1, 21)]
    first = jumped.index(True)
    assert 0 < first and first * DT_S <= 1.0 and all(jumped[first:])


def test_a_teleporting_obstacle_is_refused():
    gate = Plausibility(10.0, (3.0, 3.0, 3.0))
    assert gate.check(_track(100.0, 0.0)) is None
    assert gate.check(_track(100.05, 0.5)) is None
    assert gate.check(_track(100.1, 13.0)) is not None  # a 12 m jump in 50 ms
    assert gate.check(_track(100.1, 1.0)) is None
    assert gate.refused == 1


def test_fleetview_keeps_the_real_state_and_counts_the_forged():
    view = FleetView([0, 1], 0, DT_S, 0.1, 1.5, 2.0, v_max_mps=10.0)
    base = time.time() - 1.0
    for k in range(20):
        t = base + k * DT_S
        view.add_state(_state(1, t, 5.0 * (t - base)), now_s=t + 0.01)
        view.add_state(_state(1, t + 0.001, 5.0 * (t - base) + 3.0), now_s=t + 0.01)
    assert view.refused == 20 and view.refused_why.startswith("implausible")
    snap = view.snapshot(view.snapshot_time(base + 19 * DT_S + 0.1))
    assert snap.ids == [1]
    measured_s = snap.time_s - snap.state.age_s[0]  # the real state, not the one 3 m ahead
    assert abs(snap.state.position_ned_m[0, 0] - 5.0 * (measured_s - base)) < 1e-6


class _Bus:
    def __init__(self, fleet: str) -> None:
        self.keys = Keys(fleet)
        self.bad = RateLimited(logging.getLogger("test"), "bad")


def test_only_the_first_mission_go_counts_and_none_from_far_ahead():
    d = Daemon(load_config(EXAMPLE, 0))
    d.bus = _Bus(d.cfg.fleet.name)  # type: ignore[assignment]
    now = time.time()
    d._on_mission(d.bus.keys.mission, MissionGo(SCHEMA_VERSION, now + MAX_GO_AHEAD_S + 3600))
    assert d.t0_s is None and d.bus.bad.count == 1
    d._on_mission(d.bus.keys.mission, MissionGo(SCHEMA_VERSION, now + 1.0))
    d._on_mission(d.bus.keys.mission, MissionGo(SCHEMA_VERSION, now + 1.0))  # the 1 Hz repeat
    assert d.t0_s == now + 1.0 and d.bus.bad.count == 1
    d._on_mission(d.bus.keys.mission, MissionGo(SCHEMA_VERSION, now - 5.0))  # an early start
    assert d.t0_s == now + 1.0 and d.bus.bad.count == 2


def _forged_feed(keys: Keys) -> list[tuple[str, bytes, float]]:
    """Vehicle 1 flying at 5 m/s for 0.5 s, then one of its states 3 m ahead of where it can
    be, then vehicle 3's key carrying a plausible state of vehicle 1 (speaking for another)."""
    base = time.time() - 1.0
    feed = [(keys.state(1), encode(_state(1, base + k * DT_S, 5.0 * k * DT_S)), base + k * DT_S)
            for k in range(10)]
    t = base + 10 * DT_S
    feed.append((keys.state(1), encode(_state(1, t, 5.0 * 10 * DT_S + 3.0)), t))
    feed.append((keys.state(3), encode(_state(1, t, 5.0 * 10 * DT_S)), t))
    return feed


def test_the_recorder_records_forged_states_as_refused_never_as_truth(tmp_path: Path):
    keys = Keys("f")
    recorder = Recorder(tmp_path / "r.mcap", "f", plausibility=Plausibility(10.0, (3.0, 3.0, 3.0)))
    for key, data, _ in _forged_feed(keys):
        recorder.record_sample(key, data)
    recorder.close()
    records = [m.record for m in read_recording(tmp_path / "r.mcap").messages]
    states = [r for r in records if isinstance(r, VehicleState)]
    assert [s.position_ned_m[0] for s in states] == [5.0 * k * DT_S for k in range(10)]
    refused = [(r.key, r.reason.split(":")[0]) for r in records if isinstance(r, BadSample)]
    assert refused == [(keys.state(1), "implausible"),
                       (keys.state(3), "id 1 does not match its key")]


def test_the_monitor_counts_forged_states_as_errors_and_shows_the_real_one():
    keys = Keys("f")
    model = FleetModel("f", plausibility=Plausibility(10.0, (3.0, 3.0, 3.0)))
    for key, data, recv_s in _forged_feed(keys):
        model.on_sample(key, data, recv_s)
    assert model.errors == Counter({(keys.state(1), "implausible"): 1,
                                    (keys.state(3), "id does not match key"): 1})
    shown = model.vehicles[("f", 1)].state
    assert shown is not None and shown.position_ned_m[0] == 5.0 * 9 * DT_S
    assert ("f", 3) not in model.vehicles


def test_one_id_in_two_fleets_is_two_vehicles_gated_by_their_own_limits():
    gate = Plausibility(4.0, (3.0, 3.0, 3.0), fleet="north")
    t0 = time.time()
    for k in range(10):  # north's vehicle 0 at 4 m/s, south's 80 m away at 12 m/s, interleaved
        t = t0 + k * DT_S
        assert gate.check(_state(0, t, 4.0 * k * DT_S, 4.0)) is None
        assert gate.check(_state(0, t, 80.0 - 12.0 * k * DT_S, -12.0), "south") is None
    # 12 m/s is more than north's limits allow (2.5 x 4 m/s): refused for our own vehicle
    assert gate.check(_state(1, t0, 0.0, 12.0)) is not None
    assert gate.refused == 1
