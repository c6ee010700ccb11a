"""Offline numerical simulator: fast, deterministic batches of a scenario.

Point-mass vehicles integrate the chosen acceleration over a fixed step ``dt_s`` (the
trapezoid rule of Eq. 2.9, so the model is exactly the planner's own prediction). Each vehicle
knows its own state now and sees its neighbours and the obstacles as they were
``comm_delay_s`` ago, as the paper's simulation does; the avoidance itself is
:func:`companion.avoidance.decide_formation`, the same call the companion daemon makes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.avoidance import (Decision, FormationState, Planner, Spheres, confirm,
                                 decide_formation)
from companion.scenario import Scenario

from .track import Track, scenario_obstacles


@dataclass(frozen=True)
class OfflineResult:
    track: Track
    #: decisions[k][i]: vehicle i's decision at step k.
    decisions: list[list[Decision]]


def run_offline(scenario: Scenario,
                progress: Callable[[int, int], None] | None = None) -> OfflineResult:
    """Fly ``scenario`` and return the track on the step grid; ``progress(done, steps)`` is
    called before the first step and after each one."""
    info = scenario.scenario
    planner = Planner(scenario.params())
    dt = info.dt_s
    steps = int(round(info.duration_s / dt))
    delay_steps = int(round(info.comm_delay_s / dt))
    ids = [v.id for v in scenario.vehicles]
    m = len(ids)
    target = np.array([v.target for v in scenario.vehicles], dtype=float)
    pos = np.zeros((steps + 1, m, 3))
    vel = np.zeros((steps + 1, m, 3))
    pos[0] = [v.start for v in scenario.vehicles]
    vel[0] = [v.velocity for v in scenario.vehicles]
    times = np.arange(steps + 1) * dt
    a_box = np.array(scenario.limits.accel_max)
    decisions: list[list[Decision]] = []
    accel = np.zeros((steps + 1, m, 3))  # accel[k]: applied over step k
    for k in range(steps):
        if progress is not None:
            progress(k, steps)
        seen = max(k - delay_steps, 0)
        age = (k - seen) * dt
        seen_now = scenario.obstacles_at(times[seen])
        delayed = Spheres(seen_now.centre_ned_m, seen_now.velocity_ned_mps, seen_now.radius_m,
                          np.full(len(seen_now), age))
        if info.avoidance:
            snapshot = FormationState(pos[seen], vel[seen], target, np.full(m, age), accel[seen])
            plan = decide_formation(planner, snapshot, delayed, info.strategy)
            row = [confirm(planner, plan[i], snapshot, i, pos[k, i], vel[k, i], delayed)
                   for i in range(m)]
        else:
            row = [planner.decide(pos[k, i], vel[k, i], target[i], Spheres.empty())
                   for i in range(m)]
        decisions.append(row)
        accel[k] = np.clip(np.array([d.accel_ned_mps2 for d in row]), -a_box, a_box)
        vel[k + 1] = vel[k] + accel[k] * dt
        pos[k + 1] = pos[k] + 0.5 * (vel[k] + vel[k + 1]) * dt
    if progress is not None:
        progress(steps, steps)
    track = Track(times, ids, pos, vel, target, *scenario_obstacles(scenario, times))
    return OfflineResult(track, decisions)
