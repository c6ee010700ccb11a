"""The formation decided from the members' shared rows equals the formation decided whole.

Every member evaluates only its own row of the snapshot (:func:`member_rows`) and shares it;
each member then combines the rows (:func:`plan_formation` with ``rows``). This must give
exactly what :func:`plan_formation` gives when one process evaluates every member, or the
members of a live formation would not agree.
"""

import numpy as np
import pytest

from companion.avoidance import AvoidanceParams, FormationState, Planner, Spheres, member_rows, plan_formation

PLANNER = Planner(AvoidanceParams(decision_dt_s=0.05, v_max_mps=8.0, formation_release_m=5.0))


def crowded(seed: int, m: int) -> tuple[FormationState, Spheres]:
    rng = np.random.default_rng(seed)
    pos = np.column_stack([rng.uniform(-4, 4, m), 6.0 * np.arange(m), rng.uniform(-12, -8, m)])
    vel = np.tile([6.0, 0.0, 0.0], (m, 1)) + rng.normal(0, 0.5, (m, 3))
    members = FormationState(pos, vel, pos + [80.0, 0, 0], rng.uniform(0, 0.15, m),
                             rng.uniform(-1, 1, (m, 3)))
    obstacles = Spheres.concat(
        Spheres(np.array([[20.0, 3.0 * m, -10.0]]), np.array([[0.0, -4.0, 0.0]]), np.array([4.0])),
        Spheres.vehicles(np.array([[15.0, 10.0, -10.0]]), np.array([[-5.0, 0.0, 0.0]]),
                         np.zeros(1), 1.0))
    return members, obstacles


@pytest.mark.parametrize("strategy", ["keep", "split"])
@pytest.mark.parametrize("seed", range(6))
def test_shared_rows_decide_what_the_whole_formation_decides(seed: int, strategy: str) -> None:
    members, obstacles = crowded(seed, 8)
    whole = plan_formation(PLANNER, members, obstacles, strategy)  # type: ignore[arg-type]
    rows = [member_rows(PLANNER, members, [i], obstacles, strategy)[0]  # type: ignore[arg-type]
            for i in range(8)]
    shared = plan_formation(PLANNER, members, obstacles, strategy, rows)  # type: ignore[arg-type]
    for a, b in zip(whole, shared):
        assert np.array_equal(a.accel_ned_mps2, b.accel_ned_mps2)
        assert (a.group, a.part, a.group_size, a.formation_broken, a.feasible) == \
            (b.group, b.part, b.group_size, b.formation_broken, b.feasible)
    # the obstacle is in the way: not every member's feasible set is the whole grid
    assert min(int(r[0].sum()) for r in rows) < len(PLANNER.accels)


@pytest.mark.parametrize("strategy", ["keep", "split"])
@pytest.mark.parametrize("seed", range(4))
def test_rows_evaluated_in_a_batch_are_the_rows_evaluated_alone(seed: int, strategy: str) -> None:
    """A process evaluates its members' rows in one batch; each must be the same bits as the
    row its member would evaluate alone, or members of two processes would disagree."""
    members, obstacles = crowded(seed, 8)
    batch = member_rows(PLANNER, members, [5, 0, 3, 7], obstacles, strategy)  # type: ignore[arg-type]
    for i, (feasible, index, ok) in zip([5, 0, 3, 7], batch):
        alone = member_rows(PLANNER, members, [i], obstacles, strategy)[0]  # type: ignore[arg-type]
        assert np.array_equal(feasible, alone[0]) and (index, ok) == alone[1:]
