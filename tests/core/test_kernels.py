"""The compiled loops (companion/kernels.py) are ready before the first decision and stay so.

Why: numba compiles one specialisation per argument layout. One the warm-up did not make (a
read-only view, a slice, another dtype) would be compiled by the decision that first meets it,
in the middle of a flight (measured: ~1 s for one kernel on this machine).
"""

import numpy as np

from companion import kernels
from companion.avoidance import AvoidanceParams, FormationState, Planner, Spheres, confirm, plan_formation


def _signatures() -> dict[str, int]:
    return {name: len(getattr(kernels, name).signatures)
            for name in kernels.__all__ if name not in ("warm_up", "compiled")}


def test_every_kernel_is_compiled_once_whatever_the_inputs_layout() -> None:
    kernels.warm_up()
    assert all(count == 1 for count in _signatures().values()), _signatures()
    planner = Planner(AvoidanceParams(max_altitude_m=200.0, horizon_s=None))
    timed = Planner(AvoidanceParams(horizon_s=3.0, accel_samples_per_axis=6))
    rng = np.random.default_rng(7)
    state = rng.uniform(-10, 10, (4, 3)) + [0.0, 0.0, -50.0]
    state.setflags(write=False)  # as arrays decoded from a bus message may be
    strided = np.asfortranarray(rng.uniform(-3, 3, (4, 3)))
    obstacles = Spheres(state[::2] + 5.0, strided[::2], np.array([3.0, 4.0]))
    vehicles = Spheres.vehicles(state[1:] + 2.0, strided[1:], np.zeros(3), 1.0)
    spheres = Spheres.concat(obstacles, vehicles)
    for p in (planner, timed):
        # Single decisions, feasible and not (inside a sphere, closing on its centre at 15 m/s:
        # every candidate still closes), and a formation deciding and confirming.
        p.decide(state[0], strided[0], state[0] + 100.0, spheres)
        wall = Spheres(state[:1] + [10.0, 0.0, 0.0], np.zeros((1, 3)), np.array([30.0]))
        assert not p.decide(state[0], np.array([15.0, 0, 0]), state[0] + 100.0, wall).feasible
        members = FormationState(state, strided, state + 100.0, np.array([0.0, 0.1, 0.1, 0.1]))
        plan = plan_formation(p, members, spheres, "split")
        confirm(p, plan[1], members, 1, state[1], strided[1], spheres, "split")
    assert all(count == 1 for count in _signatures().values()), _signatures()


def test_the_warm_up_is_done_once_per_process() -> None:
    first = kernels.warm_up()
    assert first > 0.0
    assert kernels.warm_up() == first
    assert Planner(AvoidanceParams()).kernels_ready_s == first
