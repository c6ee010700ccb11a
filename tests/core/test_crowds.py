"""Crowded airspace: other vehicles avoided reciprocally at range, the side rule, the floor, and
the pruning that makes it affordable. Offline flights at 8 m/s and ±5 m/s² with 0.1 s delay."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.avoidance import AvoidanceParams, Planner, Spheres
from companion.scenario import Limits, ObstacleSpec, Scenario, ScenarioInfo, VehicleSpec
from sim.metrics import summarize
from sim.offline import run_offline
from sim.sphere_swap import measure_crowd, sphere_swap

SQUARE = [(0.0, 0.0), (0.0, 6.0), (6.0, 0.0), (6.0, 6.0)]


def fly(vehicles: list[VehicleSpec], strategy: str = "keep", obstacles: tuple = (),
        duration_s: float = 30.0, avoidance: bool = True, **limits: object):
    s = Scenario(scenario=ScenarioInfo(name="t", duration_s=duration_s, dt_s=0.1, comm_delay_s=0.1,
                                       strategy=strategy, avoidance=avoidance),  # type: ignore[arg-type]
                 limits=Limits(v_max=8.0, accel_max=(5.0, 5.0, 5.0), **limits),  # type: ignore[arg-type]
                 vehicles=vehicles, obstacles=list(obstacles))
    r = run_offline(s)
    return s, r, summarize(r.track, "t", s.limits.d_safe_m, 2.0, r.timing)


def min_distance(track, a: list[int], b: list[int]) -> float:
    pos = track.vehicle_ned_m
    return float(np.linalg.norm(pos[:, a, None] - pos[:, None, b], axis=-1).min())


def square(formation: str, first_id: int, start: tuple[float, float], heading: tuple[float, float],
           length_m: float = 160.0) -> list[VehicleSpec]:
    out = []
    for k, (dn, de) in enumerate(SQUARE):
        s = (start[0] + dn - 3.0, start[1] + de - 3.0, -30.0)
        t = (s[0] + heading[0] * length_m, s[1] + heading[1] * length_m, -30.0)
        out.append(VehicleSpec(id=first_id + k, start=s, target=t, formation=formation))
    return out


def test_two_independent_vehicles_swapping_head_on_keep_apart_each_passing_right() -> None:
    _, r, summary = fly([VehicleSpec(id=0, start=(0.0, 0, -20), target=(100.0, 0, -20)),
                         VehicleSpec(id=1, start=(100.0, 0, -20), target=(0.0, 0, -20))],
                        strategy="independent", duration_s=20.0)
    assert summary["collisions"] == 0 and summary["all_arrived"]
    # d_safe 1 m plus the 1 m margin: they pass at least 2 m apart (was 0.0 m).
    assert summary["min_separation_m"] >= 2.0
    east = r.track.vehicle_ned_m[:, :, 1]
    passing = np.argmin(np.abs(r.track.vehicle_ned_m[:, 0, 0] - r.track.vehicle_ned_m[:, 1, 0]))
    assert east[passing, 0] > 0.5 and east[passing, 1] < -0.5  # each to its own right
    # Opposite sides, and neither switches side while they close (sign of the east offset).
    rel = east[:passing + 1, 0] - east[:passing + 1, 1]
    signs = np.sign(rel[np.abs(rel) > 1e-6])
    assert np.count_nonzero(np.diff(signs)) <= 1


def test_sphere_swap_of_20_has_no_pair_closer_than_2_m() -> None:
    s = sphere_swap(20, 50.0)  # defaults but 8 m/s, ±5 m/s²; 0.1 s steps and delay
    r = run_offline(s)
    start = np.array([v.start for v in s.vehicles])
    target = np.array([v.target for v in s.vehicles])
    m = measure_crowd(r.track.t_s, r.track.vehicle_ned_m, start, target, 2.0)
    assert m.pairs_too_close == 0 and m.min_separation_m >= 2.0
    assert m.makespan_s < 20.0  # 100 m at 8 m/s is 12.5 s; the crowd costs at most 7.5 s more
    assert m.mean_path_ratio < 1.2


def test_two_formations_crossing_at_right_angles_keep_apart_and_keep_their_shapes() -> None:
    vehicles = square("a", 0, (-80.0, 0.0), (1.0, 0.0)) + square("b", 4, (0.0, -80.0), (0.0, 1.0))
    _, r, summary = fly(vehicles, duration_s=40.0)
    assert summary["collisions"] == 0 and summary["all_arrived"]
    assert min_distance(r.track, [0, 1, 2, 3], [4, 5, 6, 7]) >= 2.0
    t = r.track
    for rows in ([0, 1, 2, 3], [4, 5, 6, 7]):
        slots = t.target_ned_m[rows] - t.target_ned_m[rows].mean(axis=0)
        rel = t.vehicle_ned_m[:, rows] - t.vehicle_ned_m[:, rows].mean(axis=1, keepdims=True)
        assert np.linalg.norm(rel - slots, axis=-1).max() < 1.0  # each square stays a square
    # Each formation flew as one group of 4 (a few members' ticks alone while they pass).
    sizes = [d.group_size for row in r.decisions[:200] for d in row]
    assert sizes.count(4) >= 0.95 * len(sizes)


def test_an_independent_vehicle_crossing_a_formation_keeps_2_m_from_every_member() -> None:
    vehicles = square("a", 0, (-80.0, 0.0), (1.0, 0.0))
    vehicles.append(VehicleSpec(id=9, start=(3.0, -83.0, -30.0), target=(3.0, 77.0, -30.0),
                                formation="solo"))
    _, r, summary = fly(vehicles, duration_s=40.0)
    assert summary["collisions"] == 0 and summary["all_arrived"]
    assert min_distance(r.track, [0, 1, 2, 3], [4]) >= 2.0
    # Flown straight, the crossing vehicle goes through the square: the test tests something.
    _, straight, _ = fly(vehicles, duration_s=40.0, avoidance=False)
    assert min_distance(straight.track, [0, 1, 2, 3], [4]) < 1.0


def test_the_floor_holds_when_an_obstacle_pushes_down() -> None:
    obstacle = ObstacleSpec(id="o", radius_m=8.0, start=(80.0, 0.0, -9.0), velocity=(-3.0, 0.0, 0.5))
    vehicle = VehicleSpec(id=0, start=(0.0, 0.0, -3.0), target=(150.0, 0.0, -3.0))
    _, r, summary = fly([vehicle], obstacles=(obstacle,))
    assert summary["collisions"] == 0 and summary["all_arrived"]
    assert (-r.track.vehicle_ned_m[:, 0, 2]).min() >= 2.0 - 1e-9  # the default floor, 2 m
    # The same flight with the floor far below dives under ground: the floor did the work.
    _, low, _ = fly([vehicle], obstacles=(obstacle,), min_altitude_m=-100.0)
    assert (-low.track.vehicle_ned_m[:, 0, 2]).min() < 0.0


def test_timing_counts_the_steps_and_the_deciding() -> None:
    _, r, summary = fly([VehicleSpec(id=0, start=(0.0, 0, -20), target=(20.0, 0, -20))],
                        duration_s=5.0)
    timing = summary["timing"]
    assert timing["steps"] == 50 == len(r.decisions)
    assert 0.0 < timing["decide_s"] <= timing["wall_s"]


PLANNER = Planner(AvoidanceParams(v_max_mps=8.0, accel_max_mps2=(5.0, 5.0, 5.0),
                                  accel_samples_per_axis=7))
coord = st.floats(-40, 40, allow_nan=False)
speed = st.floats(-8, 8, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(velocity=st.tuples(speed, speed, speed), target=st.tuples(coord, coord, coord),
       spheres=st.lists(st.tuples(st.tuples(coord, coord, coord), st.tuples(speed, speed, speed),
                                  st.floats(0.5, 6), st.booleans()), min_size=1, max_size=12))
def test_pruning_is_lossless(velocity, target, spheres) -> None:
    position = np.array([0.0, 0.0, -50.0])
    s = Spheres(np.array([x[0] for x in spheres]) + position, np.array([x[1] for x in spheres]),
                np.array([x[2] for x in spheres]), None, np.array([x[3] for x in spheres]))
    seen = PLANNER.constraints(position, s)
    v, t = np.array(velocity), np.array(target) + position
    pruned = PLANNER.evaluate(position, v, t, seen, prune=True)
    full = PLANNER.evaluate(position, v, t, seen, prune=False)
    np.testing.assert_array_equal(pruned.feasible, full.feasible)
    np.testing.assert_array_equal(pruned.preferred, full.preferred)
    (a, ok_a), (b, ok_b) = PLANNER.choose(pruned), PLANNER.choose(full)
    assert a[0] == b[0] and ok_a[0] == ok_b[0]
