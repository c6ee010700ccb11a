"""Check: the avoidance core's choices are the same before and after a change, bit for bit.

Run: PYTHONPATH=. .venv/bin/python benchmarks/check_same_choice.py --record ref.npz   (old code)
     PYTHONPATH=. .venv/bin/python benchmarks/check_same_choice.py --compare ref.npz  (new code)

each from the root of its checkout (a ``git worktree`` of the old commit, say): without
``PYTHONPATH=.`` a script imports the package the venv has installed, which is the main
checkout's, whichever tree the script is run from.

Why a script and not a test: the reference is the old code's output, which a test in this tree
cannot produce. 2,000 random scenes (seeded): single decisions against obstacles, cooperative
vehicles and formation neighbours, near the floor and near the speed limit; formations of 2-12
members deciding and confirming (keep, split, independent) among obstacles and other vehicles;
plus a 20-vehicle offline sphere swap. Every acceleration, feasibility flag, count of feasible
candidates and time to collision is recorded.
"""

from __future__ import annotations

import sys

import numpy as np

from companion.avoidance import AvoidanceParams, FormationState, Planner, Spheres, confirm, plan_formation
from sim.offline import run_offline
from sim.sphere_swap import sphere_swap

PARAMS = (AvoidanceParams(), AvoidanceParams(v_max_mps=8.0, accel_max_mps2=(5.0, 5.0, 5.0)),
          AvoidanceParams(accel_samples_per_axis=6, horizon_s=4.0, v_min_mps=1.0,
                          max_altitude_m=150.0, target_point="paper"))


def _obstacles(rng: np.random.Generator, centre: np.ndarray, n: int, spread: float) -> Spheres:
    return Spheres(centre + rng.uniform(-spread, spread, (n, 3)), rng.uniform(-5, 5, (n, 3)),
                   rng.uniform(1, 12, n), rng.uniform(0, 0.3, n))


def _vehicles(rng: np.random.Generator, centre: np.ndarray, n: int, spread: float) -> Spheres:
    return Spheres.vehicles(centre + rng.uniform(-spread, spread, (n, 3)),
                            rng.uniform(-8, 8, (n, 3)), rng.uniform(0, 0.2, n), 1.0)


def _row(d) -> list[float]:
    return [*d.accel_ned_mps2, float(d.feasible), float(d.candidates_feasible), float(d.group),
            float(d.part), float(d.formation_broken), float(d.group_size), d.time_to_collision_s]


def scenes(count: int = 2000) -> np.ndarray:
    rng = np.random.default_rng(20261213)
    planners = [Planner(p) for p in PARAMS]
    rows: list[list[float]] = []
    for s in range(count):
        planner = planners[s % len(planners)]
        altitude = rng.choice([3.0, 8.0, 60.0, 148.0])
        pos = np.array([0.0, 0.0, -altitude]) + rng.uniform(-2, 2, 3)
        vel = rng.uniform(-1, 1, 3) * rng.choice([2.0, 8.0, 19.5])
        target = pos + rng.uniform(-300, 300, 3)
        spread = rng.choice([15.0, 40.0, 200.0])
        obstacles = Spheres.concat(_obstacles(rng, pos, int(rng.integers(0, 12)), spread),
                                   _vehicles(rng, pos, int(rng.integers(0, 40)), spread))
        kind = s % 4
        if kind < 2:
            neighbours = (None if kind == 0 else
                          Spheres(pos + rng.uniform(-5, 5, (4, 3)), rng.uniform(-3, 3, (4, 3)),
                                  np.zeros(4), rng.uniform(0, 0.2, 4)))
            rows.append(_row(planner.decide(pos, vel, target, obstacles, neighbours)))
            continue
        m = int(rng.integers(2, 13))
        members_pos = pos + rng.uniform(-12, 12, (m, 3))
        members_vel = vel + rng.uniform(-1, 1, (m, 3))
        members = FormationState(members_pos, members_vel, members_pos + (target - pos),
                                 np.where(np.arange(m) == 0, 0.0, rng.uniform(0, 0.2, m)),
                                 rng.uniform(-2, 2, (m, 3)))
        strategy = ("keep", "split", "independent")[int(rng.integers(0, 3))]
        plan = plan_formation(planner, members, obstacles, strategy)
        rows.extend(_row(d) for d in plan)
        i = int(rng.integers(0, m))
        rows.append(_row(confirm(planner, plan[i], members, i, members_pos[i] + rng.normal(0, 0.1, 3),
                                 members_vel[i], obstacles, strategy)))
    return np.array(rows)


def swap() -> np.ndarray:
    result = run_offline(sphere_swap(20, 50.0, v_max_mps=8.0, accel_mps2=5.0))
    return result.track.vehicle_ned_m


def main(argv: list[str]) -> int:
    mode, path = argv[0], argv[1]
    got = {"scenes": scenes(), "swap": swap()}
    if mode == "--record":
        np.savez(path, **got)
        print(f"recorded {len(got['scenes'])} decisions and a {got['swap'].shape} swap track")
        return 0
    ref = np.load(path)
    same = True
    for key, value in got.items():
        equal = ref[key].shape == value.shape and np.array_equal(ref[key], value)
        diff = "" if equal else f" ({int(np.sum(ref[key] != value))} values differ)"
        print(f"{key}: {len(value)} rows, {'identical' if equal else 'DIFFERENT'}{diff}")
        same &= equal
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
