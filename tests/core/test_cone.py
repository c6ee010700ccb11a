"""Eq. 2.6 on analytic cases, the time to collision, and what the planner counts."""

import numpy as np
import pytest

from companion.avoidance import AvoidanceParams, Planner, Spheres
from companion.avoidance._planner import acceleration_grid, extrapolate, in_cone, time_to_collision

R = np.array([10.0])
AHEAD = np.array([[100.0, 0.0, 0.0]])


def cone(v: list[float], offset: np.ndarray = AHEAD, radius: np.ndarray = R) -> bool:
    return bool(in_cone(np.array([v], dtype=float), offset, radius)[0, 0])


def test_head_on_is_in_the_cone() -> None:
    assert cone([5.0, 0.0, 0.0])


def test_receding_is_outside_even_when_aimed_along_the_line() -> None:
    assert not cone([-5.0, 0.0, 0.0])


def test_tangent_is_the_boundary_and_counts_as_outside() -> None:
    # The line from the origin that touches the sphere at 100 m, radius 10: sin(beta) = 0.1.
    beta = np.arcsin(0.1)
    assert not cone([np.cos(beta), np.sin(beta), 0.0])
    assert cone([np.cos(beta * 0.99), np.sin(beta * 0.99), 0.0])
    assert not cone([np.cos(beta * 1.01), 0.0, np.sin(beta * 1.01)])


def test_zero_relative_velocity_is_outside() -> None:
    assert not cone([0.0, 0.0, 0.0])


def test_moving_obstacle_uses_the_relative_velocity() -> None:
    planner = Planner(AvoidanceParams(decision_dt_s=0.1))
    # Obstacle crossing from the east at 10 m/s, 100 m ahead: flying north at 10 m/s the
    # relative velocity is (10, 10, 0), which misses a sphere still centred ahead... and the one
    # pointed 45 degrees to the east hits it: the absolute velocity does not decide.
    obstacle = Spheres(np.array([[100.0, 100.0, 0.0]]), np.array([[0.0, -10.0, 0.0]]), R)
    north = np.array([[10.0, 0.0, 0.0]])
    assert in_cone(north - obstacle.velocity_ned_mps, obstacle.centre_ned_m, R)[0, 0]
    assert in_cone(north, obstacle.centre_ned_m, R, obstacle.velocity_ned_mps)[0, 0]
    still = Spheres(obstacle.centre_ned_m, np.zeros((1, 3)), R)
    assert not in_cone(np.array([[10.0, 0.0, 0.0]]), still.centre_ned_m, R)[0, 0]
    ev = planner.evaluate(np.zeros(3), np.array([10.0, 0.0, 0.0]), np.array([500.0, 0, 0]),
                          planner.relevant(np.zeros(3), obstacle))
    assert not ev.feasible[0, planner.zero_index]


def test_inside_the_sphere_only_receding_is_allowed() -> None:
    offset = np.array([[3.0, 0.0, 0.0]])
    assert cone([0.1, 0.0, 0.0], offset)
    assert cone([0.0, 1.0, 0.0], offset) is False  # perpendicular does not close
    assert not cone([-1.0, 0.0, 0.0], offset)
    t = time_to_collision(np.array([[1.0, 0.0, 0.0]]), offset, R)
    assert t[0, 0] == 0.0


def test_time_to_collision_head_on() -> None:
    t = time_to_collision(np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]]), AHEAD, R)
    assert t[0, 0] == pytest.approx(90.0 / 5.0)
    assert np.isinf(t[1, 0])


def test_vectorised_over_candidates_and_obstacles() -> None:
    offsets = np.array([[100.0, 0, 0], [0, 100.0, 0], [0, 0, -100.0]])
    v = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0], [-1.0, 0, 0]])
    hits = in_cone(v, offsets, np.full(3, 10.0))
    np.testing.assert_array_equal(hits, [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]])


@pytest.mark.parametrize("surface_m, seen", [(499.0, True), (501.0, False)])
def test_detection_range_counts_the_surface(surface_m: float, seen: bool) -> None:
    planner = Planner(AvoidanceParams(detection_range_m=500.0, radius_margin_m=0.0))
    obstacle = Spheres(np.array([[surface_m + 10.0, 0, 0]]), np.zeros((1, 3)), R)
    assert len(planner.relevant(np.zeros(3), obstacle)) == int(seen)


def test_obstacle_out_of_range_does_not_constrain_the_choice() -> None:
    planner = Planner(AvoidanceParams(detection_range_m=50.0, min_altitude_m=None))
    far = Spheres(np.array([[200.0, 0, 0]]), np.zeros((1, 3)), R)
    d = planner.decide(np.zeros(3), np.array([10.0, 0, 0]), np.array([400.0, 0, 0]), far)
    assert d.feasible and d.candidates_feasible == len(planner.accels)


def test_horizon_ignores_late_collisions() -> None:
    slow = np.array([[1.0, 0.0, 0.0]])  # reaches the sphere in 90 s
    for horizon_s, blocked in ((None, True), (100.0, True), (30.0, False)):
        planner = Planner(AvoidanceParams(horizon_s=horizon_s, radius_margin_m=0.0))
        ev = planner.evaluate(np.zeros(3), slow[0], np.array([500.0, 0, 0]),
                              Spheres(AHEAD, np.zeros((1, 3)), R))
        assert ev.feasible[0, planner.zero_index] == (not blocked)


def test_extrapolation_and_radius_growth_by_age() -> None:
    params = AvoidanceParams(radius_growth_mps=2.0)
    s = Spheres(np.array([[0.0, 0, 0]]), np.array([[1.0, 2.0, 0.0]]), R, np.array([0.5]))
    e = extrapolate(s, params)
    np.testing.assert_allclose(e.centre_ned_m, [[0.5, 1.0, 0.0]])
    assert e.radius_m[0] == pytest.approx(11.0)
    off = extrapolate(s, AvoidanceParams(radius_growth_mps=2.0, extrapolate=False))
    np.testing.assert_allclose(off.centre_ned_m, [[0.0, 0.0, 0.0]])


def test_acceleration_grid() -> None:
    grid = acceleration_grid(AvoidanceParams(accel_max_mps2=(3.0, 2.0, 1.0), accel_samples_per_axis=4))
    assert len(grid) == 4 ** 3 + 1  # an even grid has no zero: it is added, last
    np.testing.assert_array_equal(grid[-1], 0.0)
    assert (np.linalg.norm(grid, axis=1) == 0.0).sum() == 1
    assert np.abs(grid).max(axis=0).tolist() == [3.0, 2.0, 1.0]
    odd = acceleration_grid(AvoidanceParams(accel_samples_per_axis=5))
    assert len(odd) == 125 and (np.linalg.norm(odd, axis=1) == 0.0).sum() == 1


@pytest.mark.parametrize("change", [dict(v_min_mps=5.0, v_max_mps=1.0), dict(d_safe_m=5.0, d_th_m=4.0),
                                    dict(accel_max_mps2=(1.0, 0.0, 1.0)), dict(decision_dt_s=0.0),
                                    dict(v_max_mps=float("nan")), dict(horizon_s=-1.0),
                                    dict(min_altitude_m=float("inf")),
                                    dict(min_altitude_m=50.0, max_altitude_m=10.0)])
def test_invalid_parameters_say_what_is_wrong(change: dict) -> None:
    with pytest.raises(ValueError, match="invalid avoidance parameters"):
        AvoidanceParams(**change)
