"""Offline numerical simulator: fast, deterministic batches of a scenario.

Point-mass vehicles integrate the chosen acceleration over a fixed step ``dt_s`` (the
trapezoid rule of Eq. 2.9, so the model is exactly the planner's own prediction). Each vehicle
knows its own state now and sees the other vehicles and the obstacles as they were
``comm_delay_s`` ago, as the paper's simulation does. The avoidance is the core's, as the
companions run it: every step is :func:`companion.avoidance.fleet_step`, where the members
of a formation plan on one snapshot and confirm on their own fresh state, and a vehicle alone
decides once on its fresh state; every vehicle of a step is evaluated in one vectorised batch
(once on the fresh states, and once more on the snapshot for the members of formations when
there is a delay).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.avoidance import Decision, FormationState, Planner, Spheres, fleet_step
from companion.scenario import Scenario

from .metrics import Timing
from .track import Track, scenario_obstacles

__all__ = ["OfflineResult", "run_offline"]


@dataclass(frozen=True)
class OfflineResult:
    track: Track
    #: decisions[k][i]: vehicle i's decision at step k.
    decisions: list[list[Decision]]
    timing: Timing


def run_offline(scenario: Scenario,
                progress: Callable[[int, int], None] | None = None) -> OfflineResult:
    """Fly ``scenario`` and return the track on the step grid; ``progress(done, steps)`` is
    called before the first step and after each one."""
    wall_start = time.perf_counter()
    info = scenario.scenario
    planner = Planner(scenario.params())
    dt = info.dt_s
    steps = int(round(info.duration_s / dt))
    delay_steps = int(round(info.comm_delay_s / dt))
    ids = [v.id for v in scenario.vehicles]
    m = len(ids)
    labels = scenario.formation_labels()
    target = np.array([v.target for v in scenario.vehicles], dtype=float).reshape(m, 3)
    pos = np.zeros((steps + 1, m, 3))
    vel = np.zeros((steps + 1, m, 3))
    pos[0] = [v.start for v in scenario.vehicles]
    vel[0] = [v.velocity for v in scenario.vehicles]
    times = np.arange(steps + 1) * dt
    a_box = np.array(scenario.limits.accel_max)
    decisions: list[list[Decision]] = []
    accel = np.zeros((steps + 1, m, 3))  # accel[k]: applied over step k
    decide_s = 0.0
    for k in range(steps):
        if progress is not None:
            progress(k, steps)
        seen = max(k - delay_steps, 0)
        age = (k - seen) * dt
        seen_now = scenario.obstacles_at(times[seen])
        delayed = Spheres(seen_now.centre_ned_m, seen_now.velocity_ned_mps, seen_now.radius_m,
                          np.full(len(seen_now), age))
        tick = time.perf_counter()
        if info.avoidance:
            snapshot = FormationState(pos[seen], vel[seen], target, np.full(m, age), accel[seen])
            row = fleet_step(planner, snapshot, pos[k], vel[k], labels, delayed, info.strategy)
        else:
            ev = planner.evaluate(pos[k], vel[k], target, Spheres.empty())
            index, ok = planner.choose(ev)
            row = [planner.decision(ev, i, int(index[i]), bool(ok[i])) for i in range(m)]
        decide_s += time.perf_counter() - tick
        decisions.append(row)
        accel[k] = np.clip(np.array([d.accel_ned_mps2 for d in row]), -a_box, a_box)
        vel[k + 1] = vel[k] + accel[k] * dt
        pos[k + 1] = pos[k] + 0.5 * (vel[k] + vel[k + 1]) * dt
    if progress is not None:
        progress(steps, steps)
    track = Track(times, ids, pos, vel, target, *scenario_obstacles(scenario, times))
    return OfflineResult(track, decisions,
                         Timing(steps, decide_s, time.perf_counter() - wall_start))

