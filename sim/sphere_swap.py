"""The sphere swap, ORCA's classic crowd benchmark, as a scenario, and its crowd measures.

N vehicles start evenly spread on a sphere and fly to their antipodes, so every path crosses
the centre. A little seeded jitter (0.5 m) breaks the exact head-on symmetry, which RVO2-3D
otherwise deadlocks on. ``benchmarks/bench_vs_orca.py`` flies it in both systems and
``tests/core/test_crowds.py`` in ours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.scenario import Limits, Scenario, ScenarioInfo, VehicleSpec

from .closepairs import close_pairs
from .metrics import segment_min_distance

__all__ = ["SwapMeasures", "measure_crowd", "sphere_points", "sphere_swap"]

Arr = NDArray[np.float64]


def sphere_points(n: int, radius_m: float, seed: int = 0) -> Arr:
    """``n`` points spread evenly on a sphere (Fibonacci lattice) about the origin, jittered."""
    k = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * k / n)
    azimuth = np.pi * (1.0 + 5.0 ** 0.5) * k
    unit = np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar),
                     np.cos(polar)], axis=1)
    return radius_m * unit + np.random.default_rng(seed).uniform(-0.5, 0.5, (n, 3))


def sphere_swap(n: int, radius_m: float, *, duration_s: float | None = None, dt_s: float = 0.1,
                comm_delay_s: float = 0.1, v_max_mps: float = 8.0, accel_mps2: float = 5.0,
                seed: int = 0, **limits: object) -> Scenario:
    """The swap as a scenario of independent vehicles, centred ``radius_m + 20`` m up."""
    centre = np.array([0.0, 0.0, -(radius_m + 20.0)])
    start = centre + sphere_points(n, radius_m, seed)
    target = 2.0 * centre - start + np.random.default_rng(seed + 1).uniform(-0.5, 0.5, (n, 3))
    if duration_s is None:
        duration_s = 3.0 * 2.0 * radius_m / v_max_mps + 10.0
    return Scenario(
        scenario=ScenarioInfo(name=f"sphere_swap_{n}", duration_s=duration_s, dt_s=dt_s,
                              comm_delay_s=comm_delay_s, strategy="independent", seed=seed,
                              description=f"{n} vehicles on a {radius_m:g} m sphere swap to "
                                          "their antipodes"),
        limits=Limits(v_max=v_max_mps, accel_max=(accel_mps2,) * 3, **limits),  # type: ignore[arg-type]
        vehicles=[VehicleSpec(id=i, start=tuple(map(float, s)), target=tuple(map(float, t)))
                  for i, (s, t) in enumerate(zip(start, target))])


def _smallest(points: Arr, radius_m: float) -> float:
    """Smallest distance between two of (N, 3) points: among the pairs within the first of
    ``radius_m``, twice that, ... that holds a pair (a grid, not N² pairs)."""
    while True:
        i, j = close_pairs(points, radius_m)
        if len(i):
            return float(np.linalg.norm(points[i] - points[j], axis=1).min())
        radius_m *= 2.0


@dataclass(frozen=True)
class SwapMeasures:
    #: Distinct pairs that came closer than ``too_close_m`` at some time (between steps too).
    pairs_too_close: int
    min_separation_m: float
    #: Time by which every vehicle was within ``arrival_radius_m`` of its target (inf: never).
    makespan_s: float
    #: Mean of path length over straight-line distance.
    mean_path_ratio: float


def measure_crowd(t_s: Arr, pos: Arr, start: Arr, target: Arr, too_close_m: float,
                  arrival_radius_m: float = 2.0) -> SwapMeasures:
    """Crowd measures of a (T, N, 3) track; pairs are found per step within reach (a grid,
    :func:`sim.closepairs.close_pairs`), then their closest approach over each step's
    straight segment is checked."""
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=-1)  # (T-1, N)
    reach = too_close_m + 2.0 * float(steps.max(initial=0.0))
    close: set[tuple[int, int]] = set()
    best = np.inf
    n = pos.shape[1]
    for k in range(len(t_s) - 1):
        i, j = close_pairs(pos[k], reach)
        if not len(i):
            continue
        rel = pos[k:k + 2, i, :] - pos[k:k + 2, j, :]
        d = segment_min_distance(rel)[0]
        best = min(best, float(d.min()))
        hit = d < too_close_m
        close.update(zip(i[hit].tolist(), j[hit].tolist()))
    if best == np.inf and n > 1:  # no pair ever within reach: the nearest at the samples
        best = min(_smallest(p, reach) for p in pos)
    arrived = np.linalg.norm(pos - target[None], axis=-1) <= arrival_radius_m  # (T, N)
    first = np.where(arrived.any(axis=0), np.argmax(arrived, axis=0), -1)
    makespan = float(t_s[first].max()) if (first >= 0).all() else float("inf")
    path = steps.sum(axis=0) / np.maximum(np.linalg.norm(target - start, axis=1), 1e-9)
    return SwapMeasures(len(close), best, makespan, float(path.mean()))
