"""One airspace: the view holds every fleet's vehicles; members are the own formation of the
own fleet; everyone else is avoided (reciprocally while heard, fully once silent); shared plan
rows are kept per member and snapshot."""

from __future__ import annotations

import msgspec
import numpy as np

from companion.avoidance import AvoidanceParams, Planner
from companion.fleetview import FleetView
from companion.plans import decide_shared, own_row, pack, plan_lead_s
from companion.schema import SCHEMA_VERSION, VehicleState

PERIOD_S = 0.05
T = 1000.0


def state(vid: int, t: float, east: float, formation: str = "a", status: str = "flying",
          index: int | None = None) -> VehicleState:
    return VehicleState(SCHEMA_VERSION, vid, t, (0.0, east, -10.0), (5.0, 0.0, 0.0),
                        (0.0, 0.0, 0.0), (100.0, east, -10.0), vid if index is None else index,
                        "OFFBOARD", True, 0, status, formation)


def view(own: int = 0) -> FleetView:
    return FleetView([0, 1], own, PERIOD_S, snapshot_lag_s=0.1, staleness_s=1.0, history_s=2.0,
                     forget_s=10.0, fleet="blue", formation="a", candidates=1331)


def test_a_vehicle_of_another_fleet_with_a_clashing_id_is_avoided_not_flown_with() -> None:
    v = view()
    for vid in (0, 1):
        v.add_state(state(vid, T, 6.0 * vid), T, "blue")
    v.add_state(state(1, T, 30.0), T, "red")  # red's vehicle 1: same id, same formation name
    snap = v.snapshot(T)
    assert snap.ids == [0, 1] and snap.missing == []
    assert len(snap.others) == 1 and snap.others.centre_ned_m[0][1] == 30.0
    assert bool(snap.others.cooperative[0])  # heard: it avoids too, a reciprocal cone
    np.testing.assert_allclose(snap.state.position_ned_m[1], (0.0, 6.0, -10.0))


def test_a_state_naming_another_formation_is_avoided_not_flown_with() -> None:
    v = view()
    v.add_state(state(0, T, 0.0), T, "blue")
    v.add_state(state(1, T, 6.0, formation="zz"), T, "blue")  # unknown formation in our fleet
    snap = v.snapshot(T)
    assert snap.ids == [0] and len(snap.others) == 1


def test_a_vanished_fleet_is_avoided_by_its_last_state_braking_until_forget_s() -> None:
    v = view()
    v.add_state(state(7, T, 30.0), T, "red")
    for age in (0.5, 5.0, 9.9):
        v.add_state(state(0, T + age, 0.0), T + age, "blue")
        others = v.neighbours(T + age, members=False)
        assert len(others) == 1 and not bool(others.cooperative[0])  # silent: full cone
        # braking to a stop at 3 m/s² from 5 m/s: 5²/6 m beyond its last position
        np.testing.assert_allclose(others.centre_ned_m[0], (25.0 / 6.0, 30.0, -10.0))
        assert others.velocity_ned_mps[0].tolist() == [0.0, 0.0, 0.0]
    assert len(v.neighbours(T + 10.5, members=False)) == 0  # forgotten after forget_s


def test_plan_rows_are_kept_per_member_and_snapshot_and_used_instead_of_recomputing() -> None:
    planner = Planner(AvoidanceParams(decision_dt_s=PERIOD_S, v_max_mps=8.0))
    views = [view(0), view(1)]
    for v in views:
        for vid in (0, 1):
            v.add_state(state(vid, T - 0.01, 6.0 * vid), T, "blue")
    from companion.avoidance import Spheres

    snaps = [v.snapshot(T) for v in views]
    rows = [own_row(planner, s, i, Spheres.empty(), "keep") for i, s in enumerate(snaps)]
    assert all(r is not None for r in rows)
    # each member hears the other's row, carried by its next state
    for i, v in enumerate(views):
        other = 1 - i
        r = rows[other]
        v.add_state(msgspec.structs.replace(state(other, T + 0.01, 6.0 * other), plan_t_s=T,
                                            plan_feasible=pack(r.feasible), plan_index=r.index,
                                            plan_ok=r.ok), T + 0.02, "blue")
        r = rows[i]
        v.add_state(msgspec.structs.replace(state(i, T + 0.01, 6.0 * i), plan_t_s=T,
                                            plan_feasible=pack(r.feasible), plan_index=r.index,
                                            plan_ok=r.ok), T + 0.02, "blue")
    results = [decide_shared(planner, v, s, Spheres.empty(), "keep") for v, s in zip(views, snaps)]
    assert [n for _, n in results] == [0, 0]  # no row recomputed
    alone = decide_shared(planner, None, snaps[0], Spheres.empty(), "keep")
    assert alone[1] == 2
    for (a, _), (b, _) in ((results[0], results[1]), (results[0], alone)):
        assert [d.accel_ned_mps2.tolist() for d in a] == [d.accel_ned_mps2.tolist() for d in b]


def test_a_row_not_heard_is_evaluated_once_per_process_however_the_heard_rows_change() -> None:
    """Rows arrive while a process's daemons tick in turn, so each combines another set of heard
    rows (another digest); the rows still missing are evaluated once, by the first, and the
    decisions are those of rows evaluated afresh."""
    from companion.avoidance import Spheres
    from companion.plans import Combinations

    planner = Planner(AvoidanceParams(decision_dt_s=PERIOD_S, v_max_mps=8.0))
    v = FleetView([0, 1, 2], 0, PERIOD_S, snapshot_lag_s=0.1, staleness_s=1.0, history_s=2.0,
                  forget_s=10.0, fleet="blue", formation="a", candidates=1331)
    for vid in (0, 1, 2):
        v.add_state(state(vid, T - 0.01, 6.0 * vid, index=vid), T, "blue")
    snap, obstacles = v.snapshot(T), Spheres.empty()
    shared = Combinations()
    first = decide_shared(planner, v, snap, obstacles, "keep", shared)
    assert shared.rows_evaluated == 3 and first[1] == 3
    row = own_row(planner, snap, 0, obstacles, "keep")
    v.add_state(msgspec.structs.replace(state(0, T + 0.01, 0.0, index=0), plan_t_s=T,
                                        plan_feasible=row.packed, plan_index=row.index,
                                        plan_ok=row.ok), T + 0.02, "blue")
    assert v.snapshot(T) is snap  # measured after T: the same snapshot
    mate_planner = Planner(planner.params)  # a process mate has a planner of its own
    mate = decide_shared(mate_planner, v, snap, obstacles, "keep", shared)
    assert mate[1] == 2 and shared.rows_evaluated == 3 and shared.rows_reused == 2
    afresh = decide_shared(planner, v, snap, obstacles, "keep")
    assert [d.accel_ned_mps2.tolist() for d in mate[0]] == \
        [d.accel_ned_mps2.tolist() for d in afresh[0]]


def test_the_own_rows_of_a_process_are_evaluated_in_one_batch() -> None:
    """The first daemon of a process to plan a snapshot evaluates its mates' rows with its own;
    each mate then takes its row from there: the bits it would have evaluated alone."""
    from companion.plans import Combinations

    planner = Planner(AvoidanceParams(decision_dt_s=PERIOD_S, v_max_mps=8.0))
    v = FleetView([0, 1, 2, 3], 0, PERIOD_S, snapshot_lag_s=0.1, staleness_s=1.0, history_s=2.0,
                  forget_s=10.0, fleet="blue", formation="a", candidates=1331)
    for vid in range(4):
        v.add_state(state(vid, T - 0.01, 6.0 * vid, index=vid), T, "blue")
    v.add_state(state(7, T - 0.01, 3.0), T, "red")  # another fleet's vehicle: avoided
    snap, shared, mates = v.snapshot(T), Combinations(), {0, 1, 3}
    assert snap.avoid(2.0) is snap.avoid(2.0) and len(snap.avoid(2.0)) == 1
    first = own_row(planner, snap, 0, snap.avoid(2.0), "keep", shared, mates)
    assert shared.rows_evaluated == 3 and shared.rows_reused == 0
    rows = {vid: own_row(planner, snap, vid, snap.avoid(2.0), "keep", shared, mates)
            for vid in (1, 3)}
    assert shared.rows_evaluated == 3 and shared.rows_reused == 2
    for vid, row in {0: first, **rows}.items():
        alone = own_row(planner, snap, vid, snap.avoid(2.0), "keep")
        assert row.packed == alone.packed and (row.index, row.ok) == (alone.index, alone.ok)
    own_row(planner, snap, 2, snap.avoid(2.0), "keep", shared, mates)  # not a mate: its own
    assert shared.rows_evaluated == 4


def test_a_combination_is_taken_only_for_the_same_snapshot_rows_and_obstacles() -> None:
    """The digest's snapshot part is hashed once per snapshot; a row heard or not, another
    snapshot or other obstacles is another digest, combined afresh."""
    from companion.avoidance import Spheres
    from companion.plans import Combinations

    planner = Planner(AvoidanceParams(decision_dt_s=PERIOD_S, v_max_mps=8.0))
    v = FleetView([0, 1], 0, PERIOD_S, snapshot_lag_s=0.1, staleness_s=1.0, history_s=2.0,
                  forget_s=10.0, fleet="blue", formation="a", candidates=1331)
    for vid in (0, 1):
        v.add_state(state(vid, T - 0.01, 6.0 * vid, index=vid), T, "blue")
    snap, shared = v.snapshot(T), Combinations()
    none = Spheres.empty()
    decide_shared(planner, v, snap, none, "keep", shared)
    decide_shared(planner, v, snap, none, "keep", shared)
    assert (shared.hits, shared.misses) == (1, 1)
    row = own_row(planner, snap, 1, none, "keep")
    v.add_state(msgspec.structs.replace(state(1, T + 0.01, 6.0, index=1), plan_t_s=T,
                                        plan_feasible=row.packed, plan_index=row.index,
                                        plan_ok=row.ok), T + 0.02, "blue")
    assert v.snapshot(T) is snap
    decide_shared(planner, v, snap, none, "keep", shared)  # a row heard now
    obstacle = Spheres(np.array([[30.0, 3.0, -10.0]]), np.zeros((1, 3)), np.array([3.0]))
    decide_shared(planner, v, snap, obstacle, "keep", shared)
    decide_shared(planner, v, snap, none, "split", shared)
    assert (shared.hits, shared.misses) == (1, 4)
    decide_shared(planner, v, snap, obstacle, "keep", shared)
    assert (shared.hits, shared.misses) == (2, 4)


def test_a_row_of_another_grid_is_refused_and_counted() -> None:
    v = view()
    v.add_state(msgspec.structs.replace(state(1, T, 6.0), plan_t_s=T, plan_feasible=b"\xff" * 3,
                                        plan_index=0, plan_ok=True), T, "blue")
    assert v.plan(1, T) is None and v.refused == 1


def test_the_lead_is_half_the_lag_in_whole_periods() -> None:
    assert plan_lead_s(0.1, 0.05) == 0.05
    assert abs(plan_lead_s(0.3, 0.05) - 0.15) < 1e-12
    assert plan_lead_s(0.05, 0.05) == 0.0  # too short a lag to share: every member computes


def test_a_fleet_file_with_two_formations_gives_each_vehicle_its_own_members(tmp_path) -> None:
    from companion.config import load_config

    path = tmp_path / "fleet.toml"
    # only the formations are under test: the bus's credentials do not matter here
    path.write_text('[fleet]\nname = "blue"\n[zenoh]\ninsecure = true\n' + "".join(
        f'[[vehicles]]\nid = {i}\ntarget = [100.0, {6.0 * i}, -10.0]\nformation = "{f}"\n'
        for i, f in ((0, "a"), (1, "b"), (2, "a"), (3, "b"))))
    c0, c3 = load_config(path, 0), load_config(path, 3)
    assert (c0.formation, c0.members, c0.index) == ("a", [0, 2], 0)
    assert (c3.formation, c3.members, c3.index) == ("b", [1, 3], 1)
    assert c0.fleet_formations == {0: "a", 1: "b", 2: "a", 3: "b"}


async def test_the_daemon_avoids_another_fleet_and_logs_a_formation_mismatch(caplog) -> None:
    from tests.companion.test_safety import daemon

    d, _, bus = daemon()
    now = __import__("time").time()
    with caplog.at_level("INFO", logger="companion.daemon"):
        d._on_state("fleet/red/vehicles/0/state", state(0, now, 30.0, formation=""))
        d._on_state(bus.keys.state(1), state(1, now, 6.0, formation="zz", index=1))
    heard = [r.fields for r in caplog.records if r.getMessage() == "fleet_heard"]  # type: ignore[attr-defined]
    mismatch = [r.fields for r in caplog.records if r.getMessage() == "formation_mismatch"]  # type: ignore[attr-defined]
    assert [f["fleet"] for f in heard] == ["red"]
    assert mismatch[0]["vehicle"] == 1 and mismatch[0]["formation"] == "zz"
    assert d.not_member.count == 1
    assert 1 not in d.view.snapshot(now).ids  # vehicle 1 is not flown with ...
    assert len(d.view.neighbours(now, members=False)) == 2  # ... but avoided, as is red's 0
