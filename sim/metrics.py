"""One yardstick for every flight: the offline simulator, the live run and a recording's report
all reduce to a :class:`~sim.track.Track` on a common time grid and are judged by
:func:`summarize`.

Distances are checked at every step and between steps: over one step each relative position is
taken to move on a straight segment, and the segment's closest point counts, so a fast crossing
between two samples cannot hide.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .track import Arr, Track

__all__ = ["Timing", "gaps", "segment_min_distance", "summarize"]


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


def gaps(t_s: Arr, observed: NDArray[np.bool_]) -> list[list[float]]:
    """The intervals ``[first, last]`` (grid times) where ``observed`` is false."""
    edges = np.diff(np.concatenate([[0], (~observed).astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [[round(float(t_s[a]), 3), round(float(t_s[b]), 3)] for a, b in zip(starts, ends)]


#: Pair distances are computed this many (step x pair) values at a time: a 1000-vehicle
#: track has 500,000 pairs, whose (T, pairs) matrix would not fit in memory at once.
_PAIR_CHUNK = 2_000_000
#: Up to this many vehicles every pair is measured at every step; above it, only the pairs
#: near each other (:func:`_near_pairs`).
ALL_PAIRS_MAX = 64
#: Pairs nearer than this (beyond d_safe and a step's motion) are measured at each step; a
#: vehicle whose nearest approach is farther is measured against every other one.
NEAR_M = 10.0


def _pairs(veh: Arr, d_safe_m: float) -> tuple[int, Arr]:
    """Collision events between vehicles and each vehicle's smallest distance to another (inf:
    never observed together), over every pair (:func:`_near_pairs` for a crowd)."""
    m = veh.shape[1]
    if m < 2:
        return 0, np.full(m, np.inf)
    if m > ALL_PAIRS_MAX:
        return _near_pairs(veh, d_safe_m)
    i, j = np.triu_indices(m, 1)
    return _all_pairs(veh, i, j, d_safe_m)


def _all_pairs(veh: Arr, i_all: NDArray[np.intp], j_all: NDArray[np.intp],
               d_safe_m: float) -> tuple[int, Arr]:
    """:func:`_pairs` over the pairs ``(i_all, j_all)`` at every step, in chunks of pairs."""
    nearest = np.full(veh.shape[1], np.inf)
    events = 0
    step = max(1, _PAIR_CHUNK // max(len(veh), 1))
    for lo in range(0, len(i_all), step):
        i, j = i_all[lo:lo + step], j_all[lo:lo + step]
        d = np.nan_to_num(_per_step(veh[:, i, :] - veh[:, j, :]), nan=np.inf)
        events += _events(d < d_safe_m)
        closest = d.min(axis=0)
        np.minimum.at(nearest, i, closest)
        np.minimum.at(nearest, j, closest)
    return events, nearest


def _near_pairs(veh: Arr, d_safe_m: float) -> tuple[int, Arr]:
    """:func:`_pairs` of a crowd from the pairs near each other at each step, the same
    numbers as every pair gives.

    Over step k a pair's distance (the segment's closest point, or the sample) is at least its
    distance at t_k less what the two moved in the step, so a pair farther than
    ``g + 2 s_k`` at t_k (g = max(d_safe, NEAR_M), s_k the longest step any vehicle made)
    stays beyond g over the step: it is neither in collision nor anyone's nearest below g.
    Those nearer (:func:`sim.closepairs.close_pairs`, 1 mm wider) are measured exactly as
    :func:`_all_pairs` measures them, each step by itself; a vehicle whose nearest is still
    beyond g is then measured against every other vehicle over the whole track.
    """
    t_count, m = veh.shape[0], veh.shape[1]
    from .closepairs import close_pairs  # numba: compiled (or loaded) when a crowd is judged

    moved = np.nan_to_num(np.linalg.norm(np.diff(veh, axis=0), axis=-1), nan=0.0)
    longest = np.concatenate([moved.max(axis=1, initial=0.0), [0.0]])
    near_m = max(d_safe_m, NEAR_M)
    nearest = np.full(m, np.inf)
    events = 0
    before = np.empty(0, dtype=np.intp)
    for k in range(t_count):
        i, j = close_pairs(veh[k], near_m + 2.0 * longest[k] + 1e-3)
        if not len(i):
            before = np.empty(0, dtype=np.intp)
            continue
        d = np.nan_to_num(_per_step(veh[k:k + 2, i, :] - veh[k:k + 2, j, :]), nan=np.inf)[0]
        hit = d < d_safe_m
        now = i[hit] * m + j[hit]
        events += int(np.count_nonzero(~np.isin(now, before, assume_unique=True)))
        before = now
        np.minimum.at(nearest, i, d)
        np.minimum.at(nearest, j, d)
    for a in np.flatnonzero(~(nearest <= near_m)):
        others = np.delete(np.arange(m), a)
        _, alone = _all_pairs(veh, np.full(m - 1, a), others, np.inf)
        nearest[a] = alone[a]
    return events, nearest


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def summarize(track: Track, scenario: str, d_safe_m: float, arrival_radius_m: float,
              timing: Timing | None = None, faults: Sequence[str] = (),
              unready: Sequence[int] = ()) -> dict[str, Any]:
    """The ``summary.json`` object; its keys are a contract other tools rely on.

    ``timing`` is null when unknown (a recording judged afterwards). ``faults`` (runner
    faults, bus outages, a truncated recording, vehicles not ready) and each vehicle's
    ``gaps_s`` (grid intervals without a state: not judged there) say what the numbers do not
    cover."""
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
            "gaps_s": gaps(t, ~np.isnan(veh[:, k, 0])),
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
        "faults": list(faults),
        "unready": list(unready),
    }
