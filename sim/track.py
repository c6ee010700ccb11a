"""What every flight reduces to before it is judged: a :class:`Track`, positions on a common
time grid, local NED.

The offline simulator fills one directly on its step grid. A live run and a recording's report
both build theirs from bus samples with :func:`track_from_states`, on the same grid from the
mission go (:func:`time_grid`) and by the same resampling (:func:`resample`), so the two agree
on everything about the vehicles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

from companion.schema import ObstacleTrack, VehicleState

if TYPE_CHECKING:
    from companion.scenario import Scenario

__all__ = ["GAP_S", "GRID_DT_S", "Arr", "ObstaclePaths", "Sample", "Track", "resample",
           "scenario_obstacles", "time_grid", "track_from_states", "tracked_obstacles"]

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


class ObstaclePaths(NamedTuple):
    """The obstacle fields of a :class:`Track`, in its field order (``Track(..., *paths)``)."""

    ids: list[str]
    ned_m: Arr  # (T, N, 3)
    vel_ned_mps: Arr  # (T, N, 3)
    radius_m: Arr  # (N,)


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


def scenario_obstacles(scenario: Scenario, t_s: Arr) -> ObstaclePaths:
    """A scenario's true obstacles on ``t_s`` (scenario time)."""
    return ObstaclePaths([o.id for o in scenario.obstacles], *scenario.obstacle_paths(t_s),
                         np.array([o.radius_m for o in scenario.obstacles], dtype=float))


def tracked_obstacles(t_s: Arr, t0_s: float, tracks: Sequence[ObstacleTrack]) -> ObstaclePaths:
    """Obstacle tracks as heard on the bus, resampled onto ``t_s``; radius: each one's newest."""
    ids = sorted({o.id for o in tracks})
    centre, vel = resample(t_s, t0_s, [[(o.t_meas_s, o.centre_ned_m, o.velocity_ned_mps)
                                        for o in tracks if o.id == oid] for oid in ids])
    radius = [max((o for o in tracks if o.id == oid), key=lambda o: o.t_meas_s).radius_m
              for oid in ids]
    return ObstaclePaths(ids, centre, vel, np.array(radius, dtype=float))


def track_from_states(t_s: Arr, t0_s: float, states: Sequence[VehicleState],
                      obstacles: ObstaclePaths, vehicle_ids: Sequence[int] | None = None,
                      target_ned_m: Sequence[Sequence[float]] | None = None) -> Track:
    """The one builder of a Track from published vehicle states (mission go at wall ``t0_s``).

    ``vehicle_ids`` default to every id heard, sorted; ``target_ned_m`` to each vehicle's newest
    published target after the go (before it, a vehicle's target is its start)."""
    ids = sorted({s.id for s in states}) if vehicle_ids is None else list(vehicle_ids)
    pos, vel = resample(t_s, t0_s, [[(s.t_meas_s, s.position_ned_m, s.velocity_ned_mps)
                                     for s in states if s.id == vid] for vid in ids])
    if target_ned_m is None:
        target_ned_m = []
        for vid in ids:
            own = [s for s in states if s.id == vid]
            flown = [s for s in own if s.t_meas_s >= t0_s] or own
            target_ned_m.append(max(flown, key=lambda s: s.t_meas_s).target_ned_m)
    return Track(t_s, ids, pos, vel, np.array(target_ned_m, dtype=float), *obstacles)
