"""Acceleration selection (Eqs. 2.7-2.9): the property that matters, and the edge cases."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.avoidance import AvoidanceParams, Planner, Spheres
from companion.avoidance._planner import in_cone

PARAMS = AvoidanceParams(v_min_mps=0.5, v_max_mps=15.0, accel_max_mps2=(4.0, 4.0, 2.0),
                         accel_samples_per_axis=7, decision_dt_s=0.1, radius_margin_m=0.0,
                         detection_range_m=300.0)
PLANNER = Planner(PARAMS)

coord = st.floats(-200, 200, allow_nan=False)
speed = st.floats(-12, 12, allow_nan=False)
vec = st.tuples(coord, coord, coord)
vel = st.tuples(speed, speed, speed)


@settings(max_examples=300, deadline=None)
@given(position=vec, velocity=vel, target=vec,
       obstacles=st.lists(st.tuples(vec, vel, st.floats(1, 30)), min_size=0, max_size=6))
def test_a_feasible_decision_leaves_every_cone_and_keeps_the_speed_limits(
        position, velocity, target, obstacles) -> None:
    p, v, t = (np.array(x, dtype=float) for x in (position, velocity, target))
    spheres = Spheres(np.array([o[0] for o in obstacles], dtype=float).reshape(-1, 3),
                      np.array([o[1] for o in obstacles], dtype=float).reshape(-1, 3),
                      np.array([o[2] for o in obstacles], dtype=float))
    d = PLANNER.decide(p, v, t, spheres)
    assert np.all(np.abs(d.accel_ned_mps2) <= np.array(PARAMS.accel_max_mps2) + 1e-12)
    if not d.feasible:
        assert d.candidates_feasible == 0
        return
    v_next = v + d.accel_ned_mps2 * PARAMS.decision_dt_s
    assert PARAMS.v_min_mps - 1e-9 <= np.linalg.norm(v_next) <= PARAMS.v_max_mps + 1e-9
    seen = PLANNER.relevant(p, spheres)
    assert not in_cone(v_next[None], seen.centre_ned_m - p, seen.radius_m, seen.velocity_ned_mps).any()
    for n in range(len(seen)):  # and one sphere at a time, on the relative velocity itself
        rel = (v_next - seen.velocity_ned_mps[n])[None]
        assert not in_cone(rel, seen.centre_ned_m[n:n + 1] - p, seen.radius_m[n:n + 1]).any()


def test_free_space_heads_for_the_target_and_is_deterministic() -> None:
    planner = Planner(AvoidanceParams(accel_max_mps2=(3.0, 3.0, 3.0)))
    d1 = planner.decide(np.zeros(3), np.zeros(3), np.array([100.0, 0, 0]), Spheres.empty())
    d2 = planner.decide(np.zeros(3), np.zeros(3), np.array([100.0, 0, 0]), Spheres.empty())
    np.testing.assert_array_equal(d1.accel_ned_mps2, [3.0, 0.0, 0.0])
    np.testing.assert_array_equal(d1.accel_ned_mps2, d2.accel_ned_mps2)


def test_stopping_target_point_brakes_before_the_target() -> None:
    planner = Planner(AvoidanceParams(accel_max_mps2=(3.0, 3.0, 3.0)))
    # 15 m/s, 30 m short of the target: braking distance 225/6 = 37.5 m > 30 m, so brake now.
    d = planner.decide(np.zeros(3), np.array([15.0, 0, 0]), np.array([30.0, 0, 0]), Spheres.empty())
    assert d.accel_ned_mps2[0] < 0
    paper = Planner(AvoidanceParams(accel_max_mps2=(3.0, 3.0, 3.0), target_point="paper"))
    d = paper.decide(np.zeros(3), np.array([15.0, 0, 0]), np.array([30.0, 0, 0]), Spheres.empty())
    assert d.accel_ned_mps2[0] > 0  # the paper's rule still accelerates: it will overshoot


def test_tie_break_prefers_the_smallest_acceleration() -> None:
    # At the target and at rest every candidate that stays has equal cost only for zero.
    planner = Planner(AvoidanceParams())
    d = planner.decide(np.zeros(3), np.zeros(3), np.zeros(3), Spheres.empty())
    np.testing.assert_array_equal(d.accel_ned_mps2, 0.0)


def test_no_feasible_acceleration_gives_the_least_bad_flagged() -> None:
    planner = Planner(AvoidanceParams(accel_max_mps2=(1.0, 1.0, 1.0), radius_margin_m=0.0))
    wall = Spheres(np.array([[30.0, 0, 0]]), np.zeros((1, 3)), np.array([20.0]))
    d = planner.decide(np.zeros(3), np.array([15.0, 0, 0]), np.array([100.0, 0, 0]), wall)
    assert not d.feasible and d.candidates_feasible == 0
    # Least bad: the latest collision, i.e. braking hard while turning away.
    assert d.accel_ned_mps2[0] == -1.0
    rel = np.array([15.0, 0, 0]) + planner.accels * 0.1
    from companion.avoidance._planner import time_to_collision
    ttc = time_to_collision(rel, wall.centre_ned_m, wall.radius_m)[:, 0]
    assert d.time_to_collision_s == ttc.max()


def test_speed_limits_bound_the_next_velocity() -> None:
    planner = Planner(AvoidanceParams(v_max_mps=10.0))
    d = planner.decide(np.zeros(3), np.array([10.0, 0, 0]), np.array([1000.0, 0, 0]), Spheres.empty())
    assert np.linalg.norm(np.array([10.0, 0, 0]) + d.accel_ned_mps2 * 0.1) <= 10.0 + 1e-9


def test_a_vehicle_a_hair_from_an_obstacles_centre_does_not_close_on_it() -> None:
    # Hypothesis found this: 2.8e-110 m below the centre, the offset rounds to zero in the
    # float32 cone products, so every velocity looked like receding and the decision
    # (feasible) kept descending toward the centre. Inside a sphere only the sign of w·l
    # counts, which is now taken on the offset scaled to the order of 1.
    planner = Planner(PARAMS)
    obstacle = Spheres(np.zeros((1, 3)), np.zeros((1, 3)), np.array([1.0]))
    position = np.array([0.0, 0.0, 2.764076182211857e-110])
    d = planner.decide(position, np.zeros(3), np.zeros(3), obstacle)
    v_next = d.accel_ned_mps2 * PARAMS.decision_dt_s
    assert not in_cone(v_next[None], -position[None], np.array([1.0]))[0, 0]
    assert not d.feasible or v_next[2] >= 0.0  # not toward the centre, which is above (-d)
    # At the very centre no velocity closes on it: all are outside its cone, as Eq. 2.6 says.
    at_centre = planner.decide(np.zeros(3), np.zeros(3), np.array([10.0, 0, 0]), obstacle)
    free = planner.decide(np.zeros(3), np.zeros(3), np.array([10.0, 0, 0]), Spheres.empty())
    assert at_centre.feasible and at_centre.candidates_feasible == free.candidates_feasible


def test_a_non_finite_own_state_is_never_a_feasible_decision() -> None:
    # The inputs are checked where they enter (companion/link.py, the bus schema, scenario
    # files); behind them the core still must not call a NaN/inf state feasible: the companion
    # then takes the least-bad choice and says so. Same in the compiled loops as in numpy.
    planner = Planner(AvoidanceParams())
    obstacle = Spheres(np.array([[20.0, 0, -50]]), np.zeros((1, 3)), np.array([5.0]))
    p, v, t = np.array([0.0, 0, -50]), np.array([5.0, 0, 0]), np.array([100.0, 0, -50])
    bad = [(p, np.array([np.nan, 0, 0]), t), (np.array([0, np.nan, -50.0]), v, t),
           (p, v, np.array([np.nan, 0, -50])), (p, np.array([np.inf, 0, 0]), t)]
    for position, velocity, target in bad:
        d = planner.decide(position, velocity, target, obstacle)
        assert not d.feasible
        assert np.all(np.abs(d.accel_ned_mps2) <= 3.0)


@settings(max_examples=300, deadline=None)
@given(wanted=st.tuples(*[st.sampled_from([0.0, 0.3, 0.6, -0.45, 1.5, 2.9]) for _ in range(3)]),
       seed=st.integers(0, 2**32 - 1))
def test_nearest_feasible_is_the_lexsort_choice(wanted, seed) -> None:
    """The confirmation's nearest-candidate pick takes what a full lexsort of the distances
    (``np.linalg.norm``) takes, ties included: ``wanted`` halfway between grid points makes
    ties in distance, the costs are few values with NaN among them."""
    rng = np.random.default_rng(seed)
    k = len(PLANNER.accels)
    feasible = rng.random(k) < rng.uniform(0.01, 1.0)
    feasible[rng.integers(k)] = True
    cost = rng.choice([0.0, 1.0, 2.5, np.nan], k)
    w = np.array(wanted)
    near = np.where(feasible, np.linalg.norm(PLANNER.accels - w, axis=1), np.inf)
    expected = int(np.lexsort((np.arange(k), cost, near))[0])
    assert PLANNER.nearest_feasible(feasible, w, cost) == expected
    assert PLANNER.nearest_feasible(feasible, np.full(3, np.nan), cost) == -1
    assert PLANNER.nearest_feasible(np.zeros(k, bool), w, cost) == -1


def test_index_of_finds_grid_candidates_only() -> None:
    for k in (0, PLANNER.zero_index, len(PLANNER.accels) - 1):
        assert PLANNER.index_of(PLANNER.accels[k]) == k
    assert PLANNER.index_of(PLANNER.accels[1] + 1e-9) is None
    assert PLANNER.index_of(np.full(3, np.nan)) is None
