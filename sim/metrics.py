"""One yardstick for every flight: the offline simulator, the live run and a recording's report
all reduce to a :class:`Track` on a common time grid and are judged by :func:`summarize`.

Distances are checked at every step and between steps: over one step each relative position is
taken to move on a straight segment, and the segment's closest point counts, so a fast crossing
between two samples cannot hide.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

Arr = NDArray[np.float64]


@dataclass(frozen=True)
class Track:
    """Positions on a common time grid, local NED. NaN where a vehicle was not observed."""

    t_s: Arr  # (T,)
    vehicle_ids: list[int]
    vehicle_ned_m: Arr  # (T, M, 3)
    vehicle_vel_ned_mps: Arr  # (T, M, 3)
    target_ned_m: Arr  # (M, 3)
    obstacle_ids: list[str]
    obstacle_ned_m: Arr  # (T, N, 3)
    obstacle_vel_ned_mps: Arr  # (T, N, 3)
    obstacle_radius_m: Arr  # (N,)


#: The common grid of live runs and reports: 20 Hz from the mission go (t = 0).
GRID_DT_S = 0.05
#: Samples further apart than this leave the time between them unobserved (NaN), not
#: interpolated: e.g. a vehicle whose companion was dead.
GAP_S = 0.5

#: One object's samples: (measurement time s, position NED m, velocity NED m/s).
Sample = tuple[float, Sequence[float], Sequence[float]]


def time_grid(duration_s: float) -> Arr:
    """t = 0, GRID_DT_S, ... up to ``duration_s`` (scenario time, from the mission go)."""
    return np.arange(0.0, duration_s + GRID_DT_S / 2, GRID_DT_S)


def resample(t_s: Arr, t0_s: float, objects: Sequence[Sequence[Sample]]) -> tuple[Arr, Arr]:
    """Each object's samples resampled (linear) onto ``t_s`` (scenario time, wall = t0 + t):
    positions and velocities (T, K, 3), NaN before the first sample, after the last and in gaps
    longer than GAP_S. Duplicate measurement times count once (the last one heard)."""
    pos = np.full((len(t_s), len(objects), 3), np.nan)
    vel = np.full((len(t_s), len(objects), 3), np.nan)
    for k, samples in enumerate(objects):
        rows = sorted({t: (t, p, v) for t, p, v in samples}.values(), key=lambda x: x[0])
        if len(rows) < 2:
            continue
        ts = np.array([x[0] for x in rows]) - t0_s
        p = np.array([x[1] for x in rows], dtype=float)
        v = np.array([x[2] for x in rows], dtype=float)
        after = np.searchsorted(ts, t_s)
        gap = np.full(len(t_s), np.inf)
        inside = (after > 0) & (after < len(ts))
        gap[inside] = ts[after[inside]] - ts[after[inside] - 1]
        seen = ((t_s >= ts[0]) & (t_s <= ts[-1]) & (gap <= GAP_S)) | np.isin(t_s, ts)
        for axis in range(3):
            pos[seen, k, axis] = np.interp(t_s[seen], ts, p[:, axis])
            vel[seen, k, axis] = np.interp(t_s[seen], ts, v[:, axis])
    return pos, vel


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


def unflown_summary(out_dir: Path, scenario: str, vehicle_ids: Sequence[int],
                    faults: Sequence[str], unready: Sequence[int] = ()) -> dict[str, Any]:
    """``summary.json`` of a flight that never got its go: the same keys, nothing judged,
    nobody arrived, and the reason in ``faults``."""
    summary = {"scenario": scenario, "duration_s": 0.0, "collisions": 0,
               "min_obstacle_clearance_m": None, "min_separation_m": None, "all_arrived": False,
               "vehicles": {str(v): {"arrived": False, "arrival_time_s": None,
                                     "path_length_m": 0.0, "min_obstacle_distance_m": {},
                                     "min_neighbour_distance_m": None, "gaps_s": []}
                            for v in vehicle_ids},
               "faults": list(faults), "unready": list(unready)}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


TRAJECTORY_COLUMNS = ("t_s", "kind", "id", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps",
                      "radius_m")


def write_trajectory_csv(track: Track, path: Path) -> None:
    """``trajectory.csv``: one row per object per step (columns in the README)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRAJECTORY_COLUMNS)
        for k, t in enumerate(track.t_s):
            for i, vid in enumerate(track.vehicle_ids):
                if not np.isnan(track.vehicle_ned_m[k, i, 0]):
                    w.writerow([f"{t:.3f}", "vehicle", vid,
                                *(f"{x:.3f}" for x in track.vehicle_ned_m[k, i]),
                                *(f"{x:.3f}" for x in track.vehicle_vel_ned_mps[k, i]), ""])
            for o, oid in enumerate(track.obstacle_ids):
                w.writerow([f"{t:.3f}", "obstacle", oid,
                            *(f"{x:.3f}" for x in track.obstacle_ned_m[k, o]),
                            *(f"{x:.3f}" for x in track.obstacle_vel_ned_mps[k, o]),
                            f"{track.obstacle_radius_m[o]:.3f}"])


def write_outputs(track: Track, out_dir: Path, scenario: str, d_safe_m: float,
                  arrival_radius_m: float, faults: Sequence[str] = (),
                  unready: Sequence[int] = ()) -> dict[str, Any]:
    """Write summary.json, trajectory.csv and the figures to ``out_dir``; return the summary."""
    from .figures import plot_all  # matplotlib is slow to import; only here

    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarize(track, scenario, d_safe_m, arrival_radius_m, faults, unready)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_trajectory_csv(track, out_dir / "trajectory.csv")
    plot_all(track, out_dir, scenario, d_safe_m)
    return summary
