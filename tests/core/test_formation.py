"""Formation keeping, splitting (Table 1 as reconstructed) and avoidance inside the formation."""

import numpy as np
import pytest

from companion.avoidance import (
    AvoidanceParams,
    Decision,
    FormationState,
    Part,
    Planner,
    Spheres,
    confirm,
    plan_formation,
)
from companion.avoidance._planner import in_cone
from companion.avoidance._splitting import split_part

PARAMS = AvoidanceParams(accel_max_mps2=(3.0, 3.0, 3.0), decision_dt_s=0.1, radius_margin_m=0.0,
                         formation_release_m=5.0)
PLANNER = Planner(PARAMS)
CROSS = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [-10, 0, 0], [0, -10, 0]])


def formation(velocity: list[float], shift: float = 600.0) -> FormationState:
    v = np.tile(np.array(velocity, dtype=float), (5, 1))
    return FormationState(CROSS.copy(), v, CROSS + [shift, 0, 0], np.zeros(5))


def outside_all_cones(members: FormationState, d: Decision, i: int, obstacles: Spheres) -> bool:
    v_next = members.velocity_ned_mps[i] + d.accel_ned_mps2 * PARAMS.decision_dt_s
    seen = PLANNER.relevant(members.position_ned_m[i], obstacles)
    return not in_cone(v_next[None], seen.centre_ned_m - members.position_ned_m[i], seen.radius_m,
                       seen.velocity_ned_mps).any()


def test_keeping_in_free_space_flies_one_common_acceleration() -> None:
    decisions = plan_formation(PLANNER, formation([10.0, 0, 0]), Spheres.empty(), "keep")
    accels = np.array([d.accel_ned_mps2 for d in decisions])
    assert np.ptp(accels, axis=0).max() == 0.0
    assert all(d.group == 0 and d.group_size == 5 and d.feasible for d in decisions)


def test_keeping_takes_the_members_acceleration_that_every_member_accepts() -> None:
    members = formation([15.0, 0, 0])
    # An obstacle ahead of UAV3 (east wing) only: UAV3's own best dodges it; the formation
    # must fly an acceleration that keeps UAV3 out too.
    obstacle = Spheres(np.array([[400.0, 10.0, 0.0]]), np.zeros((1, 3)), np.array([5.0]))
    alone = PLANNER.decide(CROSS[0], members.velocity_ned_mps[0], members.target_ned_m[0], obstacle)
    decisions = plan_formation(PLANNER, members, obstacle, "keep")
    common = decisions[0].accel_ned_mps2
    assert all(np.array_equal(d.accel_ned_mps2, common) for d in decisions)
    assert all(outside_all_cones(members, decisions[0], i, obstacle) for i in range(5))
    assert not np.array_equal(common, alone.accel_ned_mps2)  # UAV1 alone would not have turned
    own_best = PLANNER.decide(CROSS[2], members.velocity_ned_mps[2], members.target_ned_m[2], obstacle)
    assert np.array_equal(common, own_best.accel_ned_mps2)


def test_keeping_falls_back_to_the_grid_when_no_member_best_is_common() -> None:
    members = formation([15.0, 0, 0])
    # An obstacle ahead between UAV1 and the east wing (found by a random search): every
    # member's own best dodge sends some other member into the cone.
    obstacles = Spheres(np.array([[368.0, 4.0, 2.0]]), np.zeros((1, 3)), np.array([5.0]))
    bests = [PLANNER.decide(CROSS[i], members.velocity_ned_mps[i], members.target_ned_m[i],
                            obstacles).accel_ned_mps2 for i in range(5)]
    decisions = plan_formation(PLANNER, members, obstacles, "keep")
    common = decisions[0].accel_ned_mps2
    assert all(np.array_equal(d.accel_ned_mps2, common) for d in decisions)
    assert all(outside_all_cones(members, decisions[0], i, obstacles) for i in range(5))
    assert not any(np.array_equal(common, b) for b in bests)
    assert not any(d.formation_broken for d in decisions)


def test_keeping_without_any_common_acceleration_flies_alone_flagged() -> None:
    members = formation([15.0, 0, 0])
    # A wall of obstacles that no single acceleration clears for every member at once.
    centres = np.array([[40.0, y, z] for y in (-14.0, 0.0, 14.0) for z in (-14.0, 0.0, 14.0)])
    walls = Spheres(centres, np.zeros((9, 3)), np.full(9, 6.5))
    decisions = plan_formation(PLANNER, members, walls, "keep")
    assert all(d.formation_broken and d.group_size == 1 for d in decisions)


def _x_formation() -> tuple[np.ndarray, np.ndarray]:
    """The X of paper_splitting: centre and four corners across the path, flying north."""
    pos = np.array([[0.0, 0, 0], [0, -3.5, 3.5], [0, 3.5, 3.5], [0, 3.5, -3.5], [0, -3.5, -3.5]])
    return pos, np.tile([15.0, 0.0, 0.0], (5, 1))


@pytest.mark.parametrize("corner, part", [(4, Part.I), (3, Part.II), (2, Part.III), (1, Part.IV)])
def test_each_part_is_reached_by_the_member_passing_there(corner: int, part: Part) -> None:
    # Flying north, the obstacle ahead: x' is east (right), up is -down. A corner member whose
    # next velocity points away from the axis on its own side passes through its own quarter.
    pos, vel = _x_formation()
    obstacle = np.array([60.0, 0.0, 0.0])
    outward = np.array([0.0, np.sign(pos[corner, 1]), np.sign(pos[corner, 2])])
    got = split_part(pos[corner], vel[corner] + outward, pos.mean(axis=0), obstacle, np.zeros(3))
    assert got == part


def test_part_follows_the_velocity_not_the_position() -> None:
    pos, vel = _x_formation()
    # Upper-left member (I) steering down-right goes through part III.
    got = split_part(pos[4], vel[4] + [0.0, 1.0, 1.0], pos.mean(axis=0), np.array([60.0, 0, 0]),
                     np.zeros(3))
    assert got == Part.III


def test_splitting_around_a_head_on_obstacle_uses_all_four_parts() -> None:
    pos, vel = _x_formation()
    members = FormationState(pos, vel, pos + [600.0, 0, 0], np.zeros(5))
    obstacle = Spheres(np.array([[60.0, 0.0, 0.0]]), np.array([[-5.0, 0, 0]]), np.array([10.0]))
    decisions = plan_formation(Planner(AvoidanceParams(accel_max_mps2=(10.0, 10.0, 10.0))),
                                 members, obstacle, "split")
    corners = {decisions[i].part for i in range(1, 5)}
    assert corners == {Part.I, Part.II, Part.III, Part.IV}
    for d in decisions:  # same part, same group, one acceleration per group
        mates = [e for e in decisions if e.part == d.part]
        assert all(e.group == d.group and np.array_equal(e.accel_ned_mps2, d.accel_ned_mps2)
                   for e in mates)


def test_split_without_an_engaged_obstacle_is_not_split() -> None:
    pos, vel = _x_formation()
    members = FormationState(pos, vel, pos + [600.0, 0, 0], np.zeros(5))
    behind = Spheres(np.array([[-60.0, 0.0, 0.0]]), np.zeros((1, 3)), np.array([10.0]))
    assert all(d.part == Part.NONE for d in plan_formation(PLANNER, members, behind, "split"))


def test_neighbours_inside_d_th_are_obstacles_of_radius_d_safe() -> None:
    params = AvoidanceParams(d_safe_m=1.0, d_th_m=4.0, radius_margin_m=0.0)
    planner = Planner(params)
    near = Spheres(np.array([[3.0, 0, 0]]), np.zeros((1, 3)), np.zeros(1))
    far = Spheres(np.array([[5.0, 0, 0]]), np.zeros((1, 3)), np.zeros(1))
    assert planner.neighbours_as_obstacles(np.zeros(3), near).radius_m.tolist() == [1.0]
    assert len(planner.neighbours_as_obstacles(np.zeros(3), far)) == 0


def test_two_members_head_on_inside_d_th_avoid_each_other() -> None:
    pos = np.array([[0.0, 0, 0], [3.5, 0, 0]])
    vel = np.array([[2.0, 0, 0], [-2.0, 0, 0]])
    members = FormationState(pos, vel, np.array([[20.0, 0, 0], [-20.0, 0, 0]]), np.zeros(2))
    planner = Planner(AvoidanceParams(d_safe_m=1.0, d_th_m=4.0, radius_margin_m=0.0,
                                      accel_max_mps2=(10.0, 10.0, 10.0), min_altitude_m=None))
    # One formation (released this near its goal): §2.4, each member avoids the other fully.
    for d, i in zip(plan_formation(planner, members, Spheres.empty(), "keep"), (0, 1)):
        assert d.feasible
        v_next = vel[i] + d.accel_ned_mps2 * 0.1
        other = vel[1 - i]
        assert not in_cone((v_next - other)[None], (pos[1 - i] - pos[i])[None], np.array([1.0]))[0, 0]
    # Independent: two formations, reciprocal cones; each does half, both together miss.
    both = plan_formation(planner, members, Spheres.empty(), "independent")
    v_next = vel + np.array([d.accel_ned_mps2 for d in both]) * 0.1
    assert all(d.feasible for d in both)
    assert not in_cone((v_next[0] - v_next[1])[None], (pos[1] - pos[0])[None], np.array([1.0]))[0, 0]
    # Without the other as an obstacle each would fly straight at the other.
    alone = planner.decide(pos[0], vel[0], np.array([20.0, 0, 0]), Spheres.empty())
    assert in_cone((vel[0] + alone.accel_ned_mps2 * 0.1 - vel[1])[None], (pos[1] - pos[0])[None],
                   np.array([1.0]))[0, 0]


def test_confirm_keeps_the_common_acceleration_while_it_is_safe_and_breaks_when_not() -> None:
    members = formation([15.0, 0, 0])
    decisions = plan_formation(PLANNER, members, Spheres.empty(), "keep")
    kept = confirm(PLANNER, decisions[1], members, 1, CROSS[1], members.velocity_ned_mps[1],
                   Spheres.empty())
    # In its slot, with the formation's velocity: no correction, the common acceleration itself.
    np.testing.assert_array_equal(kept.accel_ned_mps2, decisions[1].accel_ned_mps2)
    assert not kept.formation_broken and kept.group_size == 5
    off_slot = confirm(PLANNER, decisions[1], members, 1, CROSS[1] + [0.0, 0.0, 2.0],
                       members.velocity_ned_mps[1], Spheres.empty())
    assert off_slot.accel_ned_mps2[2] < decisions[1].accel_ned_mps2[2]  # 2 m low: climbs back
    # Fresh news: an obstacle right ahead of UAV2 that the snapshot did not have.
    surprise = Spheres(np.array([[310.0, 0.0, 0.0]]), np.zeros((1, 3)), np.array([4.0]))
    broken = confirm(PLANNER, decisions[1], members, 1, CROSS[1], members.velocity_ned_mps[1],
                     surprise)
    assert broken.formation_broken and broken.feasible
    assert outside_all_cones(members, broken, 1, surprise)


def test_identical_snapshots_give_identical_decisions() -> None:
    members = formation([12.0, 1.0, 0])
    obstacle = Spheres(np.array([[150.0, 5.0, 0.0]]), np.array([[0.0, -2.0, 0.0]]), np.array([10.0]))
    a = plan_formation(PLANNER, members, obstacle, "keep")
    b = plan_formation(Planner(PARAMS), members, obstacle, "keep")
    for x, y in zip(a, b):
        assert np.array_equal(x.accel_ned_mps2, y.accel_ned_mps2)
        assert (x.feasible, x.group, x.part, x.group_size) == (y.feasible, y.group, y.part, y.group_size)
