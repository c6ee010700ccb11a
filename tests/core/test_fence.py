"""The geofence as a constraint of the selection (docs/geofence.md): a candidate whose stopping
path leaves the inclusion zone or enters an exclusion zone is infeasible, one that stays
inside is feasible, nothing is feasible the least-bad rule still flies (the least violation),
and a planner without a fence decides as it did (benchmarks/check_same_choice.py compares the
whole core bit for bit; here the decisions of a few scenes are compared with an empty fence).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from companion import fence_kernels
from companion.avoidance import AvoidanceParams, Circle, Fence, Planner, Spheres

SQUARE = ((0.0, 0.0), (0.0, 100.0), (100.0, 100.0), (100.0, 0.0))
FENCE = Fence(inclusion=(SQUARE,), exclusion_circles=(Circle((50.0, 50.0), 10.0),),
              exclusion=(((20.0, 70.0), (30.0, 70.0), (25.0, 80.0)),))
FENCED = Planner(AvoidanceParams(fence=FENCE))
PLAIN = Planner(AvoidanceParams())


def _candidates(planner: Planner, pos: list[float], vel: list[float]) -> np.ndarray:
    """Which candidates the limits (speed, altitude, fence) keep, for one vehicle."""
    ok, _ = planner.limits_and_cost(np.array([pos], float), np.array([vel], float),
                                    np.array([pos], float))
    return ok[0]


def _index(planner: Planner, accel: tuple[float, float, float]) -> int:
    index = planner.index_of(np.array(accel))
    assert index is not None
    return index


def test_a_candidate_heading_out_of_the_fence_is_infeasible_one_inside_feasible() -> None:
    # 4.5 m inside the north edge at 4 m/s north: pushing on stops within the margin of the edge,
    # braking stops inside it.
    ok = _candidates(FENCED, [95.5, 20.0, -10.0], [4.0, 0.0, 0.0])
    assert not ok[_index(FENCED, (3.0, 0.0, 0.0))]
    assert ok[_index(FENCED, (-3.0, 0.0, 0.0))]
    assert _candidates(PLAIN, [95.5, 20.0, -10.0], [4.0, 0.0, 0.0]).all()
    # far from every edge nothing is cut
    assert _candidates(FENCED, [40.0, 20.0, -10.0], [4.0, 0.0, 0.0]).all()


def test_an_exclusion_circle_and_polygon_cut_the_candidates_flying_into_them() -> None:
    # 8 m south of the circle's edge (centre 50, 50, radius 10) at 6 m/s north
    ok = _candidates(FENCED, [32.0, 50.0, -10.0], [6.0, 0.0, 0.0])
    assert not ok[_index(FENCED, (3.0, 0.0, 0.0))] and ok[_index(FENCED, (-3.0, 0.0, 0.0))]
    # flying east at the triangle's west edge (e = 70) from 8 m west of it
    ok = _candidates(FENCED, [24.0, 62.0, -10.0], [0.0, 6.0, 0.0])
    assert not ok[_index(FENCED, (0.0, 3.0, 0.0))] and ok[_index(FENCED, (0.0, -3.0, 0.0))]


def test_a_flight_at_the_edge_stops_inside_it_by_the_margin() -> None:
    """Point-mass flight (the planner's own model) at a target beyond the north edge: it stops
    short of the edge by at least the margin and never crosses."""
    pos, vel = np.array([50.0, 20.0, -10.0]), np.zeros(3)
    dt = FENCED.params.decision_dt_s
    north = []
    for _ in range(250):
        d = FENCED.decide(pos, vel, np.array([200.0, 20.0, -10.0]), Spheres.empty())
        new = vel + d.accel_ned_mps2 * dt
        pos, vel = pos + 0.5 * (vel + new) * dt, new
        north.append(pos[0])
    assert max(north) <= 100.0 - FENCE.margin_m
    assert north[-1] > 95.0  # it got there, it was not stopped far short
    assert abs(vel[0]) < 0.5


def test_with_every_candidate_out_the_least_bad_is_the_least_violation_and_flagged() -> None:
    # 2 m inside the edge at 8 m/s outward: no candidate can stop inside the margin
    pos, vel = np.array([98.0, 20.0, -10.0]), np.array([8.0, 0.0, 0.0])
    d = FENCED.decide(pos, vel, np.array([200.0, 20.0, -10.0]), Spheres.empty())
    assert not d.feasible and d.candidates_feasible == 0
    assert d.accel_ned_mps2[0] == -3.0  # full braking: the least violation
    violation = FENCED.fence_violation(pos[None], vel[None])[0]
    assert violation[_index(FENCED, tuple(d.accel_ned_mps2))] == violation.min()


def test_a_vehicle_outside_may_fly_back_in_but_not_farther_out() -> None:
    ok = _candidates(FENCED, [103.0, 20.0, -10.0], [0.0, 0.0, 0.0])
    assert ok[_index(FENCED, (-3.0, 0.0, 0.0))] and not ok[_index(FENCED, (3.0, 0.0, 0.0))]


def test_an_even_grid_zero_candidate_is_fenced_too() -> None:
    planner = Planner(AvoidanceParams(accel_samples_per_axis=6, fence=FENCE))
    ok = _candidates(planner, [92.3, 20.0, -10.0], [6.0, 0.0, 0.0])
    assert not ok[planner.zero_index] and ok.any()


def test_an_empty_or_far_fence_decides_as_no_fence_bit_for_bit() -> None:
    """No zone is no fence; a fence no stopping path can reach changes no decision (its test is
    skipped exactly, see fence_violation). Either way the same bits as the plain planner."""
    far = ((-1e5, -1e5), (-1e5, 1e5), (1e5, 1e5), (1e5, -1e5))
    planners = [Planner(AvoidanceParams(fence=Fence())),
                Planner(AvoidanceParams(fence=Fence(inclusion=(far,))))]
    assert planners[0].params.fence is not None and not planners[0].params.fence
    rng = np.random.default_rng(7)
    for _ in range(40):
        pos = rng.uniform(-50, 50, 3) - np.array([0, 0, 20.0])
        vel = rng.uniform(-8, 8, 3)
        target = pos + rng.uniform(-100, 100, 3)
        obstacles = Spheres(pos + rng.uniform(-20, 20, (5, 3)), rng.uniform(-3, 3, (5, 3)),
                            rng.uniform(1, 6, 5))
        want = PLAIN.decide(pos, vel, target, obstacles)
        for planner in planners:
            got = planner.decide(pos, vel, target, obstacles)
            assert np.array_equal(got.accel_ned_mps2, want.accel_ned_mps2)
            assert (got.feasible, got.candidates_feasible, got.time_to_collision_s) == (
                want.feasible, want.candidates_feasible, want.time_to_collision_s)


def test_the_compiled_clearance_is_numpys() -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(-20, 120, (500, 2))
    np.testing.assert_allclose(fence_kernels.clearance(points, *FENCE.packed()),
                               FENCE.clearance_m(points), rtol=0, atol=1e-9)


@pytest.mark.parametrize("fence, why", [
    (dict(inclusion=(((0, 0), (0, 1)),)), "inclusion[0]: need 3"),
    (dict(inclusion=(((0, 0), (0, float("nan")), (1, 0)),)), "inclusion[0]: every vertex"),
    (dict(exclusion=(((0, 0), (10, 10), (10, 0), (0, 10)),)), "exclusion[0]: edges 0-1 and 2-3"),
    (dict(exclusion=(((0, 0), (1, 1), (2, 2)),)), "no area"),
    (dict(exclusion_circles=(Circle((0, 0), 0.0),)), "exclusion_circles[0]"),
])
def test_a_bad_fence_is_refused_naming_the_zone(fence: dict, why: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ValueError, match=rf"invalid fence: .*{re.escape(why)}"):
        Fence(**fence)
