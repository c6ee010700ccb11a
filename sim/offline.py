"""Offline numerical simulator: fast, deterministic batches of a scenario.

Point-mass vehicles integrate the chosen acceleration over a fixed step ``dt_s`` (the
trapezoid rule of Eq. 2.9, so the model is exactly the planner's own prediction). Each vehicle
knows its own state now and sees the other vehicles and the obstacles as they were
``comm_delay_s`` ago, as the paper's simulation does. The avoidance is the core's, as the
companions run it: the members of a formation decide on one snapshot
(:func:`companion.avoidance.plan_formation`) and confirm on their own fresh state
(:func:`companion.avoidance.confirm_evaluated`); a vehicle alone decides once on its fresh
state. Every vehicle of a step is evaluated in one vectorised batch (once on the fresh states,
and once more on the snapshot for the members of formations when there is a delay).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from companion.avoidance import (Decision, FormationState, Planner, Spheres, confirm_evaluated,
                                 plan_formation)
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


def run_offline(scenario: Scenario) -> OfflineResult:
    """Fly ``scenario`` and return the track on the step grid."""
    wall_start = time.perf_counter()
    info = scenario.scenario
    planner = Planner(scenario.params())
    dt = info.dt_s
    steps = int(round(info.duration_s / dt))
    delay_steps = int(round(info.comm_delay_s / dt))
    ids = [v.id for v in scenario.vehicles]
    m = len(ids)
    labels = scenario.formation_labels()
    formations = [np.flatnonzero(labels == f) for f in np.unique(labels)]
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
        seen = max(k - delay_steps, 0)
        age = (k - seen) * dt
        seen_now = scenario.obstacles_at(times[seen])
        delayed = Spheres(seen_now.centre_ned_m, seen_now.velocity_ned_mps, seen_now.radius_m,
                          np.full(len(seen_now), age))
        tick = time.perf_counter()
        if info.avoidance:
            snapshot = FormationState(pos[seen], vel[seen], target, np.full(m, age), accel[seen])
            row = _decide_step(planner, snapshot, pos[k], vel[k], labels, formations, delayed,
                               info.strategy)
        else:
            ev = planner.evaluate(pos[k], vel[k], target, Spheres.empty())
            index, ok = planner.choose(ev)
            row = [planner.decision(ev, i, int(index[i]), bool(ok[i])) for i in range(m)]
        decide_s += time.perf_counter() - tick
        decisions.append(row)
        accel[k] = np.clip(np.array([d.accel_ned_mps2 for d in row]), -a_box, a_box)
        vel[k + 1] = vel[k] + accel[k] * dt
        pos[k + 1] = pos[k] + 0.5 * (vel[k] + vel[k + 1]) * dt
    track = Track(times, ids, pos, vel, target, *scenario_obstacles(scenario, times))
    return OfflineResult(track, decisions,
                         Timing(steps, decide_s, time.perf_counter() - wall_start))


def _decide_step(planner: Planner, snapshot: FormationState, own_pos: np.ndarray,
                 own_vel: np.ndarray, labels: np.ndarray, formations: list[np.ndarray],
                 obstacles: Spheres, strategy: str) -> list[Decision]:
    """Every vehicle's decision for one step, each vehicle evaluated once on its fresh state
    (and the members of formations once more on the common snapshot when it is older)."""
    m = len(own_pos)
    if planner.params.extrapolate:
        a = snapshot.age_s[:, None]
        seen_pos = snapshot.position_ned_m + snapshot.velocity_ned_mps * a + 0.5 * snapshot.accel_ned_mps2 * a * a
        seen_vel = snapshot.velocity_ned_mps + snapshot.accel_ned_mps2 * a
    else:
        seen_pos, seen_vel = snapshot.position_ned_m, snapshot.velocity_ned_mps
    seen = Spheres(seen_pos, seen_vel, planner.params.radius_growth_mps * snapshot.age_s,
                   np.zeros(m))
    own_rows = np.arange(m)
    spheres, visible = planner.scene(own_pos, own_vel, labels, seen, labels, own_rows, obstacles)
    fresh = planner.evaluate(own_pos, own_vel, snapshot.target_ned_m, spheres, visible)
    fresh_choice = planner.choose(fresh)
    groups = [f for f in formations if len(f) > 1 and strategy != "independent"]
    snap_eval, snap_choice = fresh, fresh_choice
    if groups and np.any(snapshot.age_s > 0.0):
        members = np.concatenate(groups)
        spheres, visible = planner.scene(seen_pos[members], seen_vel[members], labels[members], seen, labels,
                                         members, obstacles)
        sub = planner.evaluate(seen_pos[members], seen_vel[members], snapshot.target_ned_m[members],
                               spheres, visible)
        snap_eval, snap_choice = sub, planner.choose(sub)
        where = {int(v): i for i, v in enumerate(members)}
    else:
        where = {i: i for i in range(m)}
    out: dict[int, Decision] = {}
    for f in formations:
        if len(f) == 1 or strategy == "independent":
            for i in f:
                out[int(i)] = planner.decision(fresh, int(i), int(fresh_choice[0][i]),
                                          bool(fresh_choice[1][i]), group=int(i))
            continue
        state = FormationState(snapshot.position_ned_m[f], snapshot.velocity_ned_mps[f],
                               snapshot.target_ned_m[f], snapshot.age_s[f],
                               snapshot.accel_ned_mps2[f])
        rows = np.array([where[int(i)] for i in f])
        plan = plan_formation(planner, snap_eval, rows, snap_choice, state, seen_pos[f],
                              seen_vel[f], obstacles, strategy)  # type: ignore[arg-type]
        for j, i in enumerate(f):
            own = (int(fresh_choice[0][i]), bool(fresh_choice[1][i]))
            out[int(i)] = confirm_evaluated(planner, plan[j], fresh, int(i), own, state, seen_pos[f],
                                       seen_vel[f], j)
    return [out[i] for i in range(m)]
