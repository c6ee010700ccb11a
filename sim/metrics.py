"""One yardstick for every flight: the offline simulator, the live run and a recording's report
all reduce to a :class:`~sim.track.Track` on a common time grid and are judged by
:func:`summarize`.

Distances are checked at every step and between steps: over one step each relative position is
taken to move on a straight segment, and the segment's closest point counts, so a fast crossing
between two samples cannot hide.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .track import Arr, Track

__all__ = ["Timing", "segment_min_distance", "summarize"]


@dataclass(frozen=True)
class Timing:
    """What a flight cost: ``summary.json``'s ``timing``.

    ``steps``: decision steps (offline: simulator steps; live: decisions the companions took);
    ``decide_s``: wall time spent deciding, all vehicles together; ``wall_s``: wall time of the
    whole flight (offline: the simulation; live: from the go to the end).
    """

    steps: int
    decide_s: float
    wall_s: float

    def as_dict(self) -> dict[str, float | int]:
        return {"steps": self.steps, "decide_s": round(self.decide_s, 6),
                "wall_s": round(self.wall_s, 6)}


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


#: Pair distances are computed this many (step x pair) values at a time: a 1000-vehicle
#: track has 500,000 pairs, whose (T, pairs) matrix would not fit in memory at once.
_PAIR_CHUNK = 2_000_000


def _pairs(veh: Arr, d_safe_m: float) -> tuple[int, Arr]:
    """Collision events between vehicles and each vehicle's smallest distance to another (inf:
    never observed together), over every pair, in chunks of pairs."""
    m = veh.shape[1]
    nearest = np.full(m, np.inf)
    events = 0
    if m < 2:
        return 0, nearest
    i_all, j_all = np.triu_indices(m, 1)
    step = max(1, _PAIR_CHUNK // max(len(veh), 1))
    for lo in range(0, len(i_all), step):
        i, j = i_all[lo:lo + step], j_all[lo:lo + step]
        d = np.nan_to_num(_per_step(veh[:, i, :] - veh[:, j, :]), nan=np.inf)
        events += _events(d < d_safe_m)
        closest = d.min(axis=0)
        np.minimum.at(nearest, i, closest)
        np.minimum.at(nearest, j, closest)
    return events, nearest


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def summarize(track: Track, scenario: str, d_safe_m: float, arrival_radius_m: float,
              timing: Timing | None = None) -> dict[str, Any]:
    """The ``summary.json`` object; its keys are a contract other tools rely on.

    ``timing`` is null when unknown (a recording judged afterwards)."""
    t = track.t_s
    veh = track.vehicle_ned_m
    m, n = len(track.vehicle_ids), len(track.obstacle_ids)
    obstacle_dist = _per_step(veh[:, :, None, :] - track.obstacle_ned_m[:, None, :, :])  # (T,M,N)
    collisions = _events(obstacle_dist < track.obstacle_radius_m)
    pair_events, nearest = _pairs(veh, d_safe_m)
    collisions += pair_events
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
            "min_neighbour_distance_m": _finite(nearest[k]) if m > 1 else None,
        }
    clearance = obstacle_dist - track.obstacle_radius_m
    return {
        "scenario": scenario,
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "collisions": collisions,
        "min_obstacle_clearance_m": _nanmin(clearance) if n else None,
        "min_separation_m": _finite(nearest.min()) if m > 1 else None,
        "all_arrived": all(v["arrived"] for v in vehicles.values()),
        "vehicles": vehicles,
        "timing": timing.as_dict() if timing is not None else None,
    }
