"""The snapshot consensus: identical views give identical decisions; late, dropped or dead
members make the tick fall back to individual avoidance; stale ones are forgotten."""

from __future__ import annotations

import numpy as np

from companion.avoidance import AvoidanceParams, Planner, plan_formation
from companion.fleetview import Added, FleetView
from companion.schema import SCHEMA_VERSION, ObstacleTrack, VehicleState

PERIOD_S = 0.05


def _state(vid: int, t: float, north: float = 0.0, status: str = "flying") -> VehicleState:
    return VehicleState(SCHEMA_VERSION, vid, t, (north + t, 10.0 * vid, -10.0), (1.0, 0.0, 0.0),
                        (0.0, 0.0, 0.0), (100.0, 10.0 * vid, -10.0), vid, "OFFBOARD", True, 0, status)


def _view(own: int) -> FleetView:
    return FleetView([0, 1, 2], own, PERIOD_S, snapshot_lag_s=0.1, staleness_s=1.0, history_s=2.0)


def _feed(view: FleetView, vid: int, times: np.ndarray) -> None:
    for t in times:
        view.add_state(_state(vid, float(t)), now_s=float(t) + 0.001)


def test_members_in_any_arrival_order_decide_the_same():
    times = 1000.0 + np.arange(0, 1.0, PERIOD_S) + 0.013
    a, b = _view(0), _view(2)
    for vid in (0, 1, 2):
        _feed(a, vid, times)
    for vid in (2, 0, 1):  # other order, plus duplicates (own echo)
        _feed(b, vid, times[::-1])
        _feed(b, vid, times[-3:])
    now = float(times[-1]) + 0.02
    ta, tb = a.snapshot_time(now), b.snapshot_time(now + 0.01)  # same slot, jittered ticks
    assert ta == tb
    sa, sb = a.snapshot(ta), b.snapshot(tb)
    assert sa.ids == sb.ids == [0, 1, 2] and not sa.missing
    np.testing.assert_array_equal(sa.state.position_ned_m, sb.state.position_ned_m)
    np.testing.assert_array_equal(sa.state.age_s, sb.state.age_s)
    assert np.all(sa.state.age_s <= 3 * PERIOD_S)
    planner = Planner(AvoidanceParams(decision_dt_s=PERIOD_S))
    da = plan_formation(planner, sa.state, a.obstacles_at(ta), "keep")
    db = plan_formation(planner, sb.state, b.obstacles_at(tb), "keep")
    for x, y in zip(da, db):
        np.testing.assert_array_equal(x.accel_ned_mps2, y.accel_ned_mps2)


def test_late_or_dropped_member_is_missing_then_forgotten():
    view = _view(0)
    times = 1000.0 + np.arange(0, 1.0, PERIOD_S)
    _feed(view, 0, times)
    _feed(view, 1, times)
    _feed(view, 2, times[:10])  # member 2 stops at t=1000.45 (dropped / dead)
    late = view.snapshot(view.snapshot_time(float(times[-1])))
    assert late.ids == [0, 1] and late.missing == [2]
    neighbours = view.neighbours(float(times[-1]))
    assert len(neighbours) == 2 and neighbours.age_s.max() >= 0.49  # still avoided, aged
    _feed(view, 0, times + 1.0)
    _feed(view, 1, times + 1.0)
    gone = view.snapshot(view.snapshot_time(float(times[-1]) + 1.0))
    assert gone.ids == [0, 1] and gone.missing == []  # forgotten: formation goes on
    assert len(view.neighbours(float(times[-1]) + 1.0)) == 2  # still avoided, braked to a stop
    assert len(view.neighbours(float(times[-1]) + 20.0)) == 0  # forgotten


def test_delayed_messages_arriving_late_still_fill_the_snapshot():
    view = _view(0)
    times = 1000.0 + np.arange(0, 1.0, PERIOD_S)
    _feed(view, 0, times)
    _feed(view, 2, times)
    for t in times:  # member 1's messages each arrive 80 ms late (< snapshot lag)
        view.add_state(_state(1, float(t)), now_s=float(t) + 0.08)
    snap = view.snapshot(view.snapshot_time(float(times[-1]) + 0.09))
    assert snap.ids == [0, 1, 2] and not snap.missing


def test_non_flying_members_and_strangers_are_only_avoided():
    view = _view(0)
    view.add_state(_state(0, 1000.0), 1000.0)
    view.add_state(_state(1, 1000.0, status="failsafe"), 1000.0)
    view.add_state(_state(7, 1000.0), 1000.0)  # not a member
    snap = view.snapshot(1000.0)
    assert snap.ids == [0] and len(snap.others) == 2 and snap.missing == []  # 2: never heard


def test_future_and_misindexed_states_are_refused():
    view = _view(0)
    assert not view.add_state(_state(1, 2000.0), now_s=1000.0)
    bad_index = VehicleState(SCHEMA_VERSION, 1, 1000.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                             (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2, "", True, 0, "flying")
    assert not view.add_state(bad_index, now_s=1000.0)
    assert view.refused == 2


def test_add_says_why_and_counts_only_refusals():
    view = _view(0)
    assert view.add_state(_state(1, 1000.0), now_s=1000.0) is Added.ADDED
    assert view.add_state(_state(1, 1000.0), now_s=1000.0) is Added.DUPLICATE  # an echo
    assert view.add_state(_state(1, 2000.0), now_s=1000.0) is Added.FROM_FUTURE
    track = ObstacleTrack(SCHEMA_VERSION, "o", 1000.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, "t")
    assert view.add_obstacle(track, now_s=1000.0) is Added.BAD_RADIUS
    assert view.refused == 2
    assert [r.refused for r in Added] == [False, False, True, True, True, True, True]


def test_a_silent_obstacle_is_still_avoided_until_forget_s_with_its_age():
    from companion.schema import ObstacleTrack

    view = FleetView([0], 0, PERIOD_S, snapshot_lag_s=0.1, staleness_s=1.0, history_s=2.0,
                     forget_s=10.0)
    t = 1000.0
    view.add_obstacle(ObstacleTrack(SCHEMA_VERSION, "o", t, (50.0, 0.0, -10.0), (0.0, -5.0, 0.0),
                                    6.0, "test"), t)
    for age in (0.5, 3.0, 9.9):  # past staleness_s (1 s): kept, aged (the core grows its radius)
        seen = view.obstacles_at(t + age)
        assert len(seen) == 1 and abs(seen.age_s[0] - age) < 1e-9 and seen.radius_m[0] == 6.0
        np.testing.assert_allclose(seen.velocity_ned_mps[0], (0.0, -5.0, 0.0))
    assert len(view.obstacles_at(t + 10.1)) == 0  # forgotten after forget_s


def test_a_silent_obstacle_grows_in_the_core_and_is_still_dodged():
    """The core, fed the aged silent track, keeps a vehicle out of its predicted sphere."""
    from companion.schema import ObstacleTrack

    view = FleetView([0], 0, PERIOD_S, snapshot_lag_s=0.1, staleness_s=1.0, history_s=2.0)
    planner = Planner(AvoidanceParams(v_max_mps=8.0, decision_dt_s=PERIOD_S, radius_margin_m=1.0,
                                      radius_growth_mps=1.0))
    t = 1000.0
    # Heading at 8 m/s north toward where the obstacle, last heard 4 s ago, is predicted now.
    view.add_obstacle(ObstacleTrack(SCHEMA_VERSION, "o", t, (40.0, 4.0, -10.0), (0.0, -1.0, 0.0),
                                    4.0, "test"), t)
    seen = view.obstacles_at(t + 4.0)
    straight = planner.decide(np.array([0.0, 0.0, -10.0]), np.array([8.0, 0.0, 0.0]),
                              np.array([100.0, 0.0, -10.0]), seen)
    blind = planner.decide(np.array([0.0, 0.0, -10.0]), np.array([8.0, 0.0, 0.0]),
                           np.array([100.0, 0.0, -10.0]), view.obstacles_at(t + 11.0))
    assert np.linalg.norm(blind.accel_ned_mps2 - straight.accel_ned_mps2) > 0.1



def test_a_kept_snapshot_is_rebuilt_when_a_late_state_changes_it():
    """Snapshots are kept by time; a state measured at or before that time (late) drops it, a
    newer one does not (and the snapshot is then the one built from scratch)."""
    view = _view(0)
    times = 1000.0 + np.arange(0, 0.5, PERIOD_S)
    for vid in (0, 1, 2):
        _feed(view, vid, times[:-6] if vid == 2 else times)  # 2: 0.3 s late
    t = view.snapshot_time(float(times[-1]))
    first = view.snapshot(t)
    assert first.missing == [2] and view.snapshot(t) is first
    view.add_state(_state(0, float(times[-1]) + 0.01), now_s=float(times[-1]) + 0.02)
    assert view.snapshot(t) is first  # measured after t: cannot change it
    view.add_state(_state(2, t - 0.01), now_s=float(times[-1]) + 0.02)
    again = view.snapshot(t)
    assert again is not first and again.ids == [0, 1, 2] and not again.missing
    assert again.ids == view._snapshot(t).ids
    np.testing.assert_array_equal(again.state.position_ned_m, view._snapshot(t).state.position_ned_m)


def test_a_kept_snapshot_carries_the_obstacles_and_a_late_track_rebuilds_it():
    """The snapshot holds the tracked obstacles as of its time; a track measured at or before
    that time (late) drops the kept snapshot, so the next one avoids that obstacle too."""
    view = _view(0)
    times = 1000.0 + np.arange(0, 0.5, PERIOD_S)
    for vid in (0, 1, 2):
        _feed(view, vid, times)
    t = view.snapshot_time(float(times[-1]))
    first = view.snapshot(t)
    assert len(first.obstacles) == 0
    track = ObstacleTrack(SCHEMA_VERSION, "late", t - 0.02, (30.0, 0.0, -10.0), (0.0, 0.0, 0.0),
                          2.0, "test")
    assert view.add_obstacle(track, now_s=float(times[-1])) is Added.ADDED
    again = view.snapshot(t)
    assert again is not first and len(again.obstacles) == 1
    np.testing.assert_array_equal(again.obstacles.radius_m, view.obstacles_at(t).radius_m)


def test_pruning_keeps_what_a_recent_snapshot_sees():
    """A vehicle silent for longer than the history, then heard again: at a time inside the
    silence it is still there (silent, avoided), not forgotten by the pruning."""
    view = _view(0)  # history 2 s
    view.add_state(_state(1, 1000.0), now_s=1000.001)
    view.add_state(_state(1, 1003.0), now_s=1003.001)
    snap = view.snapshot(1002.5)
    assert len(snap.others) == 1 and not snap.others.cooperative[0]


def test_the_same_state_offered_again_is_a_duplicate_before_the_gate():
    """Each daemon of a shared view offers every sample: after the first, it is a duplicate
    (not refused, not gated again), whether the same object or an equal one (our own echo)."""
    view = _view(0)
    s = _state(1, 1000.0)
    assert view.add_state(s, now_s=1000.001) is Added.ADDED
    assert view.add_state(s, now_s=1000.002) is Added.DUPLICATE
    echoed = _state(1, 1000.0)
    assert echoed is not s and view.add_state(echoed, now_s=1000.002) is Added.DUPLICATE
    forged = _state(1, 1000.0, north=50.0)  # same time, another place: still gated
    assert view.add_state(forged, now_s=1000.002).refused and view.refused == 1


def test_neighbours_exclude_the_vehicle_asking():
    view = _view(0)
    for vid in (0, 1, 2):
        view.add_state(_state(vid, 1000.0), now_s=1000.001)
    assert len(view.neighbours(1000.01)) == 2
    east = view.neighbours(1000.01, own_id=2).centre_ned_m[:, 1]
    assert sorted(east) == [0.0, 10.0]


def test_plan_rows_kept_are_those_of_the_history_in_any_arrival_order():
    """The rows a member's states carry are kept for the slots within ``history_s`` of the
    newest row's (the rule the old pass over every kept row applied), whatever order they
    arrive in: in order, late, repeated; and each is the mask as sent."""
    import msgspec

    candidates = 20
    view = FleetView([0, 1, 2], 0, PERIOD_S, snapshot_lag_s=0.1, staleness_s=1.0,
                     history_s=2.0, candidates=candidates)
    rng = np.random.default_rng(7)
    expected: dict[int, np.ndarray] = {}
    slots = list(range(200)) + [150, 120, 199, 60, 201, 190, 203, 202]
    for n, slot in enumerate(slots):
        mask = rng.random(candidates) < 0.5
        plan_t = slot * PERIOD_S
        state = msgspec.structs.replace(
            _state(1, 0.001 * n), plan_t_s=plan_t, plan_feasible=np.packbits(mask).tobytes(),
            plan_index=3, plan_ok=True)
        assert view.add_state(state, now_s=10.0)
        expected[slot] = mask
        oldest = view.slot(plan_t - view.history_s)
        expected = {k: m for k, m in expected.items() if k >= oldest}
        rows = view.plans[1]
        assert sorted(rows) == sorted(expected)
        assert all(np.array_equal(rows[k].feasible, m) and rows[k].feasible.dtype == bool
                   for k, m in expected.items())
