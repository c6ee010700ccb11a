"""A crowd's flight is judged from the pairs near each other: the same numbers as every pair.

:func:`sim.metrics._near_pairs` (above ``ALL_PAIRS_MAX`` vehicles) measures at each step only
the pairs a grid finds near, and claims the collision events and every vehicle's nearest
approach of :func:`sim.metrics._all_pairs`, bit for bit. A crowd that crosses (collisions,
near misses between samples), with unobserved gaps and a vehicle that stays far from all the
others (its nearest is measured against every vehicle) checks it.
"""

import numpy as np

from sim import metrics
from sim.closepairs import close_pairs


def _crowd(seed: int, m: int = 90, steps: int = 120) -> np.ndarray:
    rng = np.random.default_rng(seed)
    start = rng.uniform(-40.0, 40.0, (m, 3))
    end = -start + rng.normal(0.0, 2.0, (m, 3))
    s = np.linspace(0.0, 1.0, steps)[:, None, None]
    veh = start + (end - start) * s + rng.normal(0.0, 0.3, (steps, m, 3))
    veh[:, 0] += [500.0, 0.0, 0.0]  # alone, far from everyone
    veh[30:45, 3] = np.nan  # unobserved for a while
    veh[70:, 4] = np.nan
    return veh


def test_the_near_pairs_give_every_pairs_events_and_nearest() -> None:
    for seed in (1, 2):
        veh = _crowd(seed)
        m = veh.shape[1]
        events, nearest = metrics._near_pairs(veh, 2.0)
        every = metrics._all_pairs(veh, *np.triu_indices(m, 1), 2.0)
        assert events == every[0] and events > 0
        assert np.array_equal(nearest, every[1])
        assert nearest[0] > metrics.NEAR_M  # the far one was measured against every other


def test_close_pairs_finds_every_pair_nearer_than_the_radius() -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(0.0, 100.0, (400, 3))
    points[7] = np.nan
    i, j = close_pairs(points, 9.0)
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    want = np.argwhere(np.triu(d < 9.0, 1))
    assert np.array_equal(np.stack([i, j], axis=1), want)
