"""Benchmark: one companion's decision per tick at M members, whole formation vs shared rows.

Run: .venv/bin/python benchmarks/bench_shared_rows.py [M ...]   (default 8 16 32)

A line abreast (6 m apart) at 5 m/s with one crossing obstacle, as ``bench_fleet.py`` flies it,
held in a :class:`companion.fleetview.FleetView` as a companion holds it. Printed per M (best
of 7, ms): the old tick (``plan_formation`` alone: every member's row evaluated, then the own
confirmation) and the shared-rows tick (the own row of the next snapshot, the combination of
the M shared rows, and the own confirmation), plus receiving one state with its plan row.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import _header  # benchmarks/_header.py: the run's header and footer
import msgspec

from companion.avoidance import AvoidanceParams, Planner, confirm, plan_formation
from companion.fleetview import FleetView
from companion.plans import decide_shared, own_row, pack
from companion.schema import SCHEMA_VERSION, ObstacleTrack, VehicleState

PERIOD_S, T0 = 0.05, 1_000.0


def best_ms(f: Callable[[], object], repeat: int = 7) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return min(times) * 1e3


def main(counts: list[int]) -> None:
    planner = Planner(AvoidanceParams(decision_dt_s=PERIOD_S, v_max_mps=6.0, detection_range_m=100.0))
    print(" M  whole formation  shared rows (row + combine + confirm)  one state in")
    for m in counts:
        east = [6.0 * (i - (m - 1) / 2) for i in range(m)]
        view = FleetView(list(range(m)), 0, PERIOD_S, 0.1, 1.5, 2.0, 10.0, (3.0, 3.0, 3.0), "f",
                         "", len(planner.accels))

        def state(i: int, t: float) -> VehicleState:
            return VehicleState(SCHEMA_VERSION, i, t, (5.0 * (t - T0), east[i], -10.0),
                                (5.0, 0.0, 0.0), (0.0, 0.0, 0.0), (60.0, east[i], -10.0), i,
                                "OFFBOARD", True, 0, "flying")

        for k in range(40):
            t = T0 + k * PERIOD_S + 0.01
            for i in range(m):
                view.add_state(state(i, t), t + 0.001)
            view.add_obstacle(ObstacleTrack(SCHEMA_VERSION, "o", t, (30.0, 40.0 - 4.0 * (t - T0), -10.0),
                                            (0.0, -4.0, 0.0), 4.0, "bench"), t + 0.001)
        now = T0 + 39 * PERIOD_S + 0.03
        snap = view.snapshot(view.snapshot_time(now))
        obstacles = view.obstacles_at(snap.time_s)
        rows = [own_row(planner, snap, i, obstacles, "keep") for i in range(m)]
        for i, r in enumerate(rows):
            view.add_state(msgspec.structs.replace(
                state(i, snap.time_s + 0.012), plan_t_s=snap.time_s, plan_feasible=pack(r.feasible),
                plan_index=r.index, plan_ok=r.ok), snap.time_s + 0.02)
        own = snap.state.position_ned_m[0], snap.state.velocity_ned_mps[0]

        def whole() -> None:
            plan = plan_formation(planner, snap.state, obstacles, "keep")
            confirm(planner, plan[0], snap.state, 0, *own, obstacles)

        def shared() -> None:
            own_row(planner, view.snapshot(snap.time_s), 0, obstacles, "keep")
            plan, _ = decide_shared(planner, view, view.snapshot(snap.time_s), obstacles, "keep")
            confirm(planner, plan[0], snap.state, 0, *own, obstacles)

        later = [state(3, now + 0.05 * k) for k in range(1, 9)]
        one_in = best_ms(lambda: [view.add_state(s, now + 1.0) for s in later]) / len(later)
        print(f"{m:2d}  {best_ms(whole):12.2f} ms  {best_ms(shared):21.2f} ms"
              f"  {one_in * 1e3:17.1f} us", flush=True)


if __name__ == "__main__":
    run = _header.start()
    main([int(a) for a in sys.argv[1:]] or [8, 16, 32])
    run.finish()
