"""Benchmark: time of one decision at the default sampling (11 per axis: 1331 accelerations).

Run: make bench   (or .venv/bin/python benchmarks/bench_decide.py)
Obstacles are spread at random within the detection range, so all of them count. The limits are
the documented defaults (``AvoidanceParams()``: 1 m margin, 2 m floor); the vehicles fly at
100 m, well above the floor.
"""

from __future__ import annotations

import timeit

import _header  # benchmarks/_header.py: the run's header and footer
import numpy as np

from companion.avoidance import AvoidanceParams, FormationState, Planner, Spheres, plan_formation

ALTITUDE = np.array([0.0, 0.0, -100.0])


def obstacles(n: int, rng: np.random.Generator) -> Spheres:
    return Spheres(ALTITUDE + rng.uniform(-300, 300, (n, 3)), rng.uniform(-5, 5, (n, 3)),
                   rng.uniform(2, 15, n))


def best_of(fn, repeat: int = 7, number: int = 50) -> float:
    return min(timeit.repeat(fn, repeat=repeat, number=number)) / number


def main() -> None:
    rng = np.random.default_rng(0)
    planner = Planner(AvoidanceParams())
    p, v, t = ALTITUDE.copy(), np.array([10.0, 2.0, 0.0]), ALTITUDE + [600.0, 0, 0]
    print(f"candidates per decision: {len(planner.accels)}")
    print("obstacles  single decide [ms]  formation of 5, keep [ms]")
    cross = ALTITUDE + np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [-10, 0, 0], [0, -10, 0]])
    members = FormationState(cross, np.tile(v, (5, 1)), cross + [600.0, 0, 0], np.zeros(5))
    for n in (1, 10, 100):
        obs = obstacles(n, rng)
        single = best_of(lambda: planner.decide(p, v, t, obs))
        form = best_of(lambda: plan_formation(planner, members, obs, "keep"), number=10)
        print(f"{n:9d}  {single * 1e3:18.3f}  {form * 1e3:25.3f}")


if __name__ == "__main__":
    run = _header.start()
    main()
    run.finish()
