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

Routes (:mod:`companion.routes`) are flown as the companions fly them: each formation's
members advance to the next waypoint together, on the step whose delayed snapshot has every
member within the waypoint's acceptance radius of its slot (after its hold); a leg with its own
speed is planned with ``v_max`` at that speed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np

from companion.avoidance import Decision, FormationState, Planner, Spheres, fleet_step
from companion.routes import RouteProgress, scenario_routes
from companion.scenario import Scenario

from .airframe import Airframe, AirframeRun, fly_airframe
from .metrics import Timing
from .track import Track, scenario_obstacles

__all__ = ["OfflineResult", "run_offline"]


@dataclass(frozen=True)
class OfflineResult:
    track: Track
    #: decisions[k][i]: vehicle i's decision at step k.
    decisions: list[list[Decision]]
    timing: Timing
    #: The airframe's flight (tracking lags and errors), None on the point mass.
    airframe: AirframeRun | None = None


def run_offline(scenario: Scenario,
                progress: Callable[[int, int], None] | None = None,
                airframe: Airframe | None = None,
                frozen: Mapping[int, tuple[float, float]] | None = None) -> OfflineResult:
    """Fly ``scenario`` and return the track on the step grid; ``progress(done, steps)`` is
    called before the first step and after each one. ``airframe`` None: the point mass (the
    planner's own prediction); else each vehicle flies the companion's reference law through
    that PX4-like airframe (:mod:`sim.airframe`; ``frozen``: companions frozen for a while,
    by vehicle index, see :func:`sim.airframe.fly_airframe`)."""
    wall_start = time.perf_counter()
    info = scenario.scenario
    planner = Planner(scenario.params())
    if airframe is not None and scenario.routes:
        # the airframe's flight flies each vehicle's final target: a route would be cut short
        raise ValueError("an airframe flight (--airframe) does not fly [[routes]] yet: fly the "
                         "routed scenario on the point mass (the default)")
    if frozen and (airframe is None or not info.avoidance):
        raise ValueError("frozen companions are flown on an airframe (--airframe) only")
    if airframe is not None and info.avoidance:
        flown = fly_airframe(scenario, planner, airframe, progress, frozen)
        times = np.arange(len(flown.pos)) * info.dt_s
        target = np.array([v.target for v in scenario.vehicles], dtype=float).reshape(-1, 3)
        track = Track(times, [v.id for v in scenario.vehicles], flown.pos, flown.vel, target,
                      *scenario_obstacles(scenario, times))
        return OfflineResult(track, flown.decisions,
                             Timing(len(flown.decisions), flown.decide_s,
                                    time.perf_counter() - wall_start), flown)
    dt = info.dt_s
    steps = int(round(info.duration_s / dt))
    delay_steps = int(round(info.comm_delay_s / dt))
    ids = [v.id for v in scenario.vehicles]
    m = len(ids)
    labels = scenario.formation_labels()
    target = np.array([v.target for v in scenario.vehicles], dtype=float).reshape(m, 3)
    names = [v.formation or "" for v in scenario.vehicles]
    along = {name: RouteProgress(route) for name, route in scenario_routes(scenario).items()}
    rows_of = {name: [i for i, n in enumerate(names) if n == name] for name in along}
    planners = {None: planner}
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
        speed = {}
        for name, p in along.items():
            rows = rows_of[name]
            p.observe(times[seen], [ids[i] for i in rows], pos[seen][rows],
                      info.arrival_radius_m)
            target[rows] = [p.target(ids[i]) for i in rows]
            speed[name] = p.route.speed_mps(p.index)
        for v in set(speed.values()):
            if v not in planners:
                planners[v] = Planner(replace(planner.params,
                                              v_max_mps=min(v, planner.params.v_max_mps)))
        row: list[Decision] = [None] * m  # type: ignore[list-item]
        for v in set(speed.values()):
            leg = planners[v]
            if info.avoidance:
                snapshot = FormationState(pos[seen], vel[seen], target, np.full(m, age),
                                          accel[seen])
                decided = fleet_step(leg, snapshot, pos[k], vel[k], labels, delayed,
                                     info.strategy)
            else:
                ev = leg.evaluate(pos[k], vel[k], target, Spheres.empty())
                index, ok = leg.choose(ev)
                decided = [leg.decision(ev, i, int(index[i]), bool(ok[i])) for i in range(m)]
            for name in along:
                if speed[name] == v:
                    for i in rows_of[name]:
                        row[i] = decided[i]
        decide_s += time.perf_counter() - tick
        decisions.append(row)
        accel[k] = np.clip(np.array([d.accel_ned_mps2 for d in row]), -a_box, a_box)
        vel[k + 1] = vel[k] + accel[k] * dt
        pos[k + 1] = pos[k] + 0.5 * (vel[k] + vel[k + 1]) * dt
    if progress is not None:
        progress(steps, steps)
    final = np.array([v.target for v in scenario.vehicles], dtype=float).reshape(m, 3)
    track = Track(times, ids, pos, vel, final, *scenario_obstacles(scenario, times))
    return OfflineResult(track, decisions,
                         Timing(steps, decide_s, time.perf_counter() - wall_start))

