"""The crowd's shortcuts give the same bits as the plain loops they replace.

Two shortcuts make a crowd's step cheaper (docs/scale.md), each claimed exact:

- :func:`companion.kernels.cone_feasible` (the cones on the candidates still feasible, packed)
  gives the feasible and preferred sets of :func:`companion.kernels.cone_flags` on every
  candidate;
- :func:`companion.kernels.least_bad_rows` picks, for many rows in one call, what
  :func:`companion.kernels.least_bad` picks row by row; the times to collision skip a pair no
  candidate's cone reaches, and every candidate's time of a skipped pair is inf.

A crowd is where each can go wrong (packing, skipped pairs), so each is checked on dense
random crowds with mixed plain and cooperative spheres and vehicles inside spheres.
"""

import numpy as np

from companion import kernels
from companion.avoidance import AvoidanceParams, Planner, Spheres
from companion.avoidance._planner import time_to_collision

PLANNER = Planner(AvoidanceParams(v_max_mps=8.0, accel_max_mps2=(5.0, 5.0, 5.0)))


def _crowd(rng: np.random.Generator, w: int, spread_m: float) -> tuple[np.ndarray, ...]:
    centre = rng.normal(0.0, spread_m, (w, 3)) + [0.0, 0.0, -200.0]
    vel = rng.uniform(-8.0, 8.0, (w, 3))
    radius = rng.uniform(2.0, 2.4, w)
    formation = rng.integers(0, w // 3, w).astype(np.intp)
    return centre, vel, radius, formation


def _evaluation(rng: np.random.Generator, v: int, w: int, spread_m: float):  # noqa: ANN202
    centre, vel, radius, formation = _crowd(rng, w, spread_m)
    pos = rng.normal(0.0, spread_m, (v, 3)) + [0.0, 0.0, -200.0]
    pos[: v // 4] = centre[: v // 4] + rng.normal(0.0, 1.0, (v // 4, 3))  # inside spheres
    own_vel = rng.uniform(-8.0, 8.0, (v, 3))
    seen = Spheres(centre, vel, radius, None, rng.random(w) < 0.7)
    ev = PLANNER.evaluate(pos, own_vel, pos + rng.uniform(-300, 300, (v, 3)), seen)
    return ev


def test_the_cones_on_the_packed_candidates_give_every_candidates_sets() -> None:
    rng = np.random.default_rng(3)
    for spread_m in (8.0, 25.0, 80.0):
        ev = _evaluation(rng, 60, 300, spread_m)
        pairs, starts = ev.pairs, ev.starts
        coeff, kind, widen = PLANNER._cone_coefficients(pairs)
        limits, _ = PLANNER.limits_and_cost(ev.position, ev.velocity, ev.position)
        blocked, wrong = np.zeros_like(limits), np.zeros_like(limits)
        kernels.cone_flags(pairs.vehicle, kind, coeff, widen, PLANNER._basis, blocked, wrong)
        feasible, preferred = limits.copy(), limits.copy()
        kernels.cone_feasible(starts, kind, coeff, widen, PLANNER._basis, feasible, preferred)
        assert np.array_equal(feasible, limits & ~blocked)
        assert np.array_equal(preferred, limits & ~blocked & ~wrong)
        assert 0 < feasible.sum() < limits.sum()  # some cones cut, some candidates stay


def test_the_least_bad_of_many_rows_is_each_rows_own() -> None:
    rng = np.random.default_rng(4)
    ev = _evaluation(rng, 60, 400, 10.0)
    rows = np.arange(len(ev.position))
    batch = PLANNER.least_bad_rows(ev, rows)
    p = PLANNER.params
    for row in rows:
        vertical = PLANNER._vertical_violation(ev.position[row:row + 1],
                                               ev.velocity[row:row + 1])[0]
        assert batch[row] == kernels.least_bad(ev.velocity[row], PLANNER._a_dt,
                                               p.accel_samples_per_axis, p.v_max_mps,
                                               p.v_min_mps, vertical,
                                               PLANNER.time_to_collision(ev, int(row)),
                                               ev.cost[row]), row


def test_a_pair_the_times_skip_has_no_finite_time_for_any_candidate() -> None:
    """The skip is :func:`kernels._reachable` on the plain cone: no candidate may hit it."""
    rng = np.random.default_rng(5)
    ev = _evaluation(rng, 60, 400, 15.0)
    pairs, skipped = ev.pairs, 0
    velocity = pairs.rel[:, None, :] + PLANNER._a_dt[None]
    for q in range(len(pairs)):
        (lx, ly, lz), (cx, cy, cz) = pairs.offset[q], pairs.rel[q]
        if kernels._reachable(lx, ly, lz, cx, cy, cz, (lx * lx + lz * lz) + ly * ly,
                              pairs.radius[q], False, PLANNER._reach_mps, 1.0):
            continue
        skipped += 1
        t = time_to_collision(velocity[q], pairs.offset[q:q + 1], pairs.radius[q:q + 1])
        assert np.isinf(t).all(), q
    assert 0 < skipped < len(pairs)
