"""What the geofence costs a decision: ``Planner.decide`` with and without a fence, one vehicle,
no obstacles, near an edge of the fence and far from it (best of 5 x 300 calls).

Run: PYTHONPATH=. .venv/bin/python benchmarks/bench_fence.py | tee benchmarks/bench_fence.out.txt

The fence is the one of tests/core/test_fence.py: a 100 m square, a triangle, a circle.
Timings on a shared machine are noisy; the ratio is what to compare.
"""

from __future__ import annotations

import time

import numpy as np

from companion.avoidance import AvoidanceParams, Circle, Fence, Planner, Spheres

SQUARE = ((0.0, 0.0), (0.0, 100.0), (100.0, 100.0), (100.0, 0.0))
FENCE = Fence(inclusion=(SQUARE,), exclusion_circles=(Circle((50.0, 50.0), 10.0),),
              exclusion=(((20.0, 70.0), (30.0, 70.0), (25.0, 80.0)),))


def best_us(planner: Planner, pos: np.ndarray, vel: np.ndarray, calls: int = 300) -> float:
    target, obstacles = np.array([200.0, 20.0, -10.0]), Spheres.empty()
    planner.decide(pos, vel, target, obstacles)
    runs = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(calls):
            planner.decide(pos, vel, target, obstacles)
        runs.append((time.perf_counter() - start) / calls * 1e6)
    return min(runs)


def main() -> None:
    fenced, plain = Planner(AvoidanceParams(fence=FENCE)), Planner(AvoidanceParams())
    for name, pos in (("near the north edge (4.5 m)", [95.5, 20.0, -10.0]),
                      ("far from every edge", [40.0, 20.0, -10.0])):
        p, v = np.array(pos), np.array([4.0, 0.0, 0.0])
        a, b = best_us(fenced, p, v), best_us(plain, p, v)
        print(f"{name}: fenced {a:.0f} us, no fence {b:.0f} us per decision, ratio {a / b:.2f}")


if __name__ == "__main__":
    main()
