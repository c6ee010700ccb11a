"""One yardstick for every flight: the offline simulator, the live run and a recording's report
all reduce to a :class:`~sim.track.Track` on a common time grid and are judged by
:func:`summarize`.

Distances are checked at every step and between steps: over one step each relative position is
taken to move on a straight segment, and the segment's closest point counts, so a fast crossing
between two samples cannot hide.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .track import Arr, Track

__all__ = ["gaps", "segment_min_distance", "summarize"]


def segment_min_distance(rel_ned_m: Arr) -> Arr:
    """Smallest distance over each step of relative positions (T, ..., 3): (T-1, ...)."""
    a, b = rel_ned_m[:-1], rel_ned_m[1:]
    ab = b - a
    denom = np.einsum("...j,...j->...", ab, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(-np.einsum("...j,...j->...", a, ab) / denom, 0.0, 1.0)
    s = np.where(denom > 0, s, 0.0)
    return np.linalg.norm(a + ab * s[..., None], axis=-1)


def _per_step(rel_ned_m: Arr) -> Arr:
    """Distance per step and between steps: (T,) rows, row k the min over [t_k, t_k+1]."""
    dist = np.linalg.norm(rel_ned_m, axis=-1)
    if len(rel_ned_m) < 2:
        return dist
    seg = segment_min_distance(rel_ned_m)
    out = dist.copy()
    out[:-1] = np.fmin(out[:-1], seg)
    return out


def _events(colliding: NDArray[np.bool_]) -> int:
    """Number of times a pair enters collision (rising edges along the time axis 0)."""
    before = np.vstack([np.zeros((1, *colliding.shape[1:]), bool), colliding[:-1]])
    return int(np.sum(colliding & ~before))


def _nanmin(x: Arr) -> float | None:
    return None if x.size == 0 or np.all(np.isnan(x)) else float(np.nanmin(x))


def gaps(t_s: Arr, observed: NDArray[np.bool_]) -> list[list[float]]:
    """The intervals ``[first, last]`` (grid times) where ``observed`` is false."""
    edges = np.diff(np.concatenate([[0], (~observed).astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [[round(float(t_s[a]), 3), round(float(t_s[b]), 3)] for a, b in zip(starts, ends)]


def summarize(track: Track, scenario: str, d_safe_m: float, arrival_radius_m: float,
              faults: Sequence[str] = (), unready: Sequence[int] = ()) -> dict[str, Any]:
    """The ``summary.json`` object; its keys are a contract other tools rely on.

    ``faults`` (runner faults, bus outages, a truncated recording, vehicles not ready) and each
    vehicle's ``gaps_s`` (grid intervals without a state: not judged there) say what the
    numbers do not cover."""
    t = track.t_s
    veh = track.vehicle_ned_m
    m, n = len(track.vehicle_ids), len(track.obstacle_ids)
    obstacle_dist = _per_step(veh[:, :, None, :] - track.obstacle_ned_m[:, None, :, :])  # (T,M,N)
    collisions = _events(obstacle_dist < track.obstacle_radius_m)
    pair_dist = np.full((len(t), m, m), np.nan)
    if m > 1:
        i, j = np.triu_indices(m, 1)
        d = _per_step(veh[:, i, :] - veh[:, j, :])
        pair_dist[:, i, j] = d
        pair_dist[:, j, i] = d
        collisions += _events(np.nan_to_num(d, nan=np.inf) < d_safe_m)
    to_target = np.linalg.norm(veh - track.target_ned_m[None], axis=-1)  # (T, M)
    steps = np.linalg.norm(np.diff(veh, axis=0), axis=-1)
    vehicles: dict[str, Any] = {}
    for k, vid in enumerate(track.vehicle_ids):
        reached = np.flatnonzero(to_target[:, k] <= arrival_radius_m)
        vehicles[str(vid)] = {
            "arrived": bool(reached.size),
            "arrival_time_s": float(t[reached[0]]) if reached.size else None,
            "path_length_m": float(np.nansum(steps[:, k])),
            "min_obstacle_distance_m": {oid: _nanmin(obstacle_dist[:, k, o])
                                        for o, oid in enumerate(track.obstacle_ids)},
            "min_neighbour_distance_m": _nanmin(pair_dist[:, k, :]) if m > 1 else None,
            "gaps_s": gaps(t, ~np.isnan(veh[:, k, 0])),
        }
    clearance = obstacle_dist - track.obstacle_radius_m
    return {
        "scenario": scenario,
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "collisions": collisions,
        "min_obstacle_clearance_m": _nanmin(clearance) if n else None,
        "min_separation_m": _nanmin(pair_dist) if m > 1 else None,
        "all_arrived": all(v["arrived"] for v in vehicles.values()),
        "vehicles": vehicles,
        "faults": list(faults),
        "unready": list(unready),
    }
