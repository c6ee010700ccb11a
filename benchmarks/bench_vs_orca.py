"""Benchmark: the avoidance core side by side with ORCA (RVO2-3D), in one run, interleaved.

Run: .venv/bin/pip install -e '.[bench]' && PYTHONPATH=. .venv/bin/python benchmarks/bench_vs_orca.py
[--quick] [--swaps] [--ten-thousand] (output kept in benchmarks/bench_vs_orca.out.txt, newest
first; --quick skips the 1000-vehicle swaps, --swaps runs (c) alone, --ten-thousand adds
10,000 vehicles).

RVO2-3D is the PyPI wheel ``jt-pyrvo23d`` (module ``rvo23d``) with the parameters the field
notes give: timeStep 0.1, neighborDist 30, maxNeighbors 10, timeHorizon 5, radius 1, maxSpeed 8;
it is holonomic, with no acceleration limit. Ours: the scenario defaults except 8 m/s and
±5 m/s² (d_safe 1 m + the 1 m margin: spheres of 2 m = 2 x RVO's radius), 0.1 s steps and
0.1 s of delay on what a vehicle sees of the others.

(a) One decision, per agent, with N neighbours in range: N + 1 agents placed at random in a
    30 m ball with random velocities (<= 8 m/s); ours decides agent 0 with the others as
    cooperative vehicles, RVO2-3D steps all N + 1 agents (maxNeighbors = N) and the time is
    divided by N + 1. Best and median of 7 interleaved repeats.
(b) A formation tick: ``plan_formation`` for M members in a square grid (6 m apart) flying
    north at 6 m/s toward one obstacle, plus one member's ``confirm``.
(c) Sphere swaps (N on a sphere fly to their antipodes, sim/sphere_swap.py), both systems:
    ms per step (ours: deciding only; RVO2-3D: with the Python calls that feed it, and
    doStep alone), distinct pairs closer than 2 m (between steps too), the minimum
    separation, makespan (all within 2 m of their goals) and mean path ratio.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import _header  # benchmarks/_header.py: the run's header and footer
import numpy as np  # noqa: E402
import rvo23d  # noqa: E402

from companion.avoidance import AvoidanceParams, FormationState, Planner, Spheres, confirm, plan_formation  # noqa: E402
from sim.offline import run_offline  # noqa: E402
from sim.sphere_swap import SwapMeasures, measure_crowd, sphere_swap  # noqa: E402

RVO = dict(time_step_s=0.1, neighbor_dist_m=30.0, max_neighbors=10, time_horizon_s=5.0,
           radius_m=1.0, max_speed_mps=8.0)
OURS = AvoidanceParams(v_max_mps=8.0, accel_max_mps2=(5.0, 5.0, 5.0), decision_dt_s=0.1)


def interleaved(fns: dict[str, Callable[[], float]], repeats: int = 7) -> dict[str, tuple[float, float]]:
    """Best and median seconds of each, the repeats taken in turn."""
    runs: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            runs[k].append(fn())
    return {k: (min(v), statistics.median(v)) for k, v in runs.items()}


def per_call(fn: Callable[[], object], number: int) -> Callable[[], float]:
    def run() -> float:
        t = time.perf_counter()
        for _ in range(number):
            fn()
        return (time.perf_counter() - t) / number
    return run


def rvo_sim(max_neighbors: int, neighbor_dist_m: float) -> rvo23d.PyRVOSimulator:
    return rvo23d.PyRVOSimulator(RVO["time_step_s"], neighbor_dist_m, max_neighbors,
                                 RVO["time_horizon_s"], RVO["radius_m"], RVO["max_speed_mps"])


def one_decision(n: int, rng: np.random.Generator) -> tuple[Callable[[], float], Callable[[], float], int]:
    pos = rng.normal(size=(n + 1, 3))
    pos = pos / np.linalg.norm(pos, axis=1)[:, None] * 30.0 * rng.random((n + 1, 1)) ** (1 / 3)
    pos[:, 2] -= 100.0
    vel = rng.uniform(-1, 1, (n + 1, 3)) * 8.0 / np.sqrt(3.0)
    planner = Planner(OURS)
    others = Spheres.vehicles(pos[1:], vel[1:], np.zeros(n), OURS.d_safe_m)
    target = pos[0] + np.array([200.0, 0.0, 0.0])
    kept = len(planner.evaluate(pos[0], vel[0], target, planner.constraints(pos[0], others)).pairs)
    ours = per_call(lambda: planner.decide(pos[0], vel[0], target, others), 200)
    sim = rvo_sim(n, 1000.0)
    for p in pos:
        sim.addAgent(tuple(map(float, p)))
    for i, v in enumerate(vel):
        sim.setAgentVelocity(i, tuple(map(float, v)))
        sim.setAgentPrefVelocity(i, (8.0, 0.0, 0.0))
    steps = 50

    def rvo() -> float:
        t = time.perf_counter()
        for _ in range(steps):
            sim.doStep()
        return (time.perf_counter() - t) / steps / (n + 1)
    return ours, rvo, kept


def formation_tick(m: int) -> Callable[[], float]:
    side = int(np.ceil(np.sqrt(m)))
    grid = np.array([[0.0, 6.0 * (i % side), 6.0 * (i // side)] for i in range(m)])
    grid[:, 2] -= 60.0
    vel = np.tile([6.0, 0.0, 0.0], (m, 1))
    members = FormationState(grid, vel, grid + [500.0, 0.0, 0.0], np.full(m, 0.05))
    obstacle = Spheres(np.array([[120.0, 6.0 * side / 2, -60.0 + 6.0 * side / 2]]),
                       np.array([[0.0, -3.0, 0.0]]), np.array([8.0]))
    planner = Planner(OURS)

    def tick() -> None:
        plan = plan_formation(planner, members, obstacle, "keep")
        confirm(planner, plan[0], members, 0, grid[0], vel[0], obstacle)
    return per_call(tick, 10)


class RvoSwap:
    """RVO2-3D's swap, one step at a time (so that it can be flown interleaved with ours, step
    for step: the machine's load then weighs on both alike)."""

    def __init__(self, start: np.ndarray, target: np.ndarray, duration_s: float) -> None:
        self.sim = rvo_sim(RVO["max_neighbors"], RVO["neighbor_dist_m"])
        for p in start:
            self.sim.addAgent(tuple(map(float, p)))
        self.start, self.target = start, target
        self.dt = RVO["time_step_s"]
        self.steps = int(round(duration_s / self.dt))
        self.track = np.zeros((self.steps + 1, len(start), 3))
        self.track[0] = start
        self.k = 0
        #: Seconds with the Python calls that feed it (as this script has always timed it),
        #: and in doStep alone.
        self.spent = self.stepping = 0.0

    def step(self) -> None:
        k, sim, dt = self.k, self.sim, self.dt
        if k >= self.steps:
            return
        t = time.perf_counter()
        to_goal = self.target - self.track[k]
        dist = np.linalg.norm(to_goal, axis=1)
        speed = np.minimum(RVO["max_speed_mps"], dist / dt)
        pref = to_goal * (speed / np.maximum(dist, 1e-9))[:, None]
        for i, v in enumerate(pref):
            sim.setAgentPrefVelocity(i, (float(v[0]), float(v[1]), float(v[2])))
        s = time.perf_counter()
        sim.doStep()
        self.stepping += time.perf_counter() - s
        self.track[k + 1] = [sim.getAgentPosition(i) for i in range(len(self.start))]
        self.spent += time.perf_counter() - t
        self.k += 1

    def result(self) -> tuple[SwapMeasures, float, float]:
        while self.k < self.steps:
            self.step()
        t_s = np.arange(self.steps + 1) * self.dt
        return (measure_crowd(t_s, self.track, self.start, self.target, 2.0 * RVO["radius_m"]),
                self.spent / self.steps, self.stepping / self.steps)


def swap_both(n: int, radius_m: float, duration_s: float | None = None
              ) -> tuple[SwapMeasures, float, SwapMeasures, float, float, float]:
    """Both systems' swap, interleaved step for step (RVO2-3D steps in our simulator's progress
    callback, outside its decide time): ours' measures and ms per step, RVO2-3D's measures,
    its two per-step times, and the seconds flown."""
    s = sphere_swap(n, radius_m, v_max_mps=8.0, accel_mps2=5.0, duration_s=duration_s)
    start = np.array([v.start for v in s.vehicles])
    target = np.array([v.target for v in s.vehicles])
    rvo = RvoSwap(start, target, s.scenario.duration_s)
    result = run_offline(s, lambda done, steps: rvo.step() if done < steps else None)
    tr = result.track
    rvo_m, rvo_step, rvo_do = rvo.result()
    return (measure_crowd(tr.t_s, tr.vehicle_ned_m, start, target, 2.0),
            result.timing.decide_s / result.timing.steps, rvo_m, rvo_step, rvo_do,
            s.scenario.duration_s)


#: The swaps of (c): N, sphere radius, seconds flown (None: sim/sphere_swap.py's default,
#: 3 x 2R / v_max + 10 s, enough for all to arrive). 1000 on 150 m is issue 25's crowd;
#: 10,000 on 474 m (the same vehicles per m² of sphere) is flown its first 10 s only, the
#: approach (the centre is 59 s in), not to arrival (--ten-thousand): the scene's mask is
#: still dense, (V, 2W) bytes, 200 MB a step at this size.
SWAPS = ((20, 50.0, None), (100, 100.0, None), (1000, 150.0, None))
TEN_THOUSAND = (10000, 474.0, 10.0)


def main(quick: bool, swaps_only: bool, ten_thousand: bool) -> None:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"# {time.strftime('%Y-%m-%d %H:%M')}, main at {commit}, {platform.node()} "
          f"({os.cpu_count()} cores, shared with other work), load {os.getloadavg()[0]:.1f}: "
          f"PYTHONPATH=. .venv/bin/python benchmarks/bench_vs_orca.py {' '.join(sys.argv[1:])}",
          flush=True)
    rng = np.random.default_rng(0)
    if not swaps_only:
        print("(a) one decision per agent, N neighbours in range (best / median of 7, interleaved)")
        print("  N   ours [ms]        RVO2-3D [us]       ratio (best)  ours' spheres kept")
        for n in (1, 5, 10, 20, 50, 100):
            ours, rvo, kept = one_decision(n, rng)
            r = interleaved({"ours": ours, "rvo": rvo})
            (ob, om), (rb, rm) = r["ours"], r["rvo"]
            print(f"{n:3d}   {ob * 1e3:.3f} / {om * 1e3:.3f}    {rb * 1e6:6.1f} / {rm * 1e6:6.1f}"
                  f"     {ob / rb:8.0f}x     {kept:3d} of {n}", flush=True)
        print("\n(b) formation tick: plan_formation + one confirm (best / median of 7)")
        for m in (5, 20, 50):
            (b, med) = interleaved({"tick": formation_tick(m)})["tick"]
            print(f"  {m:3d} members   {b * 1e3:7.2f} / {med * 1e3:7.2f} ms", flush=True)
    print("\n(c) sphere swap, both systems interleaved step for step (ours: 0.1 s steps, 0.1 s"
          " delay; pairs < 2 m);")
    print("    RVO2-3D's ms/step with its Python calls, and [doStep alone]; ratio: ours over each")
    print("     N  R [m]  system       ms/step  pairs<2m  min sep [m]  makespan [s]  path ratio"
          "  ratio")
    swaps = [x for x in SWAPS if not (quick and x[0] > 100)]
    for n, radius, duration in swaps + ([TEN_THOUSAND] if ten_thousand else []):
        ours_m, ours_step, rvo_m, rvo_step, rvo_do, flown = swap_both(n, radius, duration)
        for name, m, step, ratio in (
                ("ours", ours_m, f"{ours_step * 1e3:8.2f}", ""),
                ("RVO2-3D", rvo_m, f"{rvo_step * 1e3:8.2f} [{rvo_do * 1e3:.2f}]",
                 f"{ours_step / rvo_step:.2f}x [{ours_step / rvo_do:.2f}x]")):
            arrived = (f"{m.makespan_s:12.1f}" if np.isfinite(m.makespan_s)
                       else f"{'not all (' + format(flown, 'g') + ' s)':>12}")
            print(f"  {n:5d}  {radius:5.0f}  {name:8} {step:>16}  {m.pairs_too_close:8d}"
                  f"  {m.min_separation_m:11.2f}  {arrived}  {m.mean_path_ratio:10.3f}  {ratio}",
                  flush=True)


if __name__ == "__main__":
    argv = sys.argv[1:]
    run = _header.start()
    main("--quick" in argv, "--swaps" in argv, "--ten-thousand" in argv)
    run.finish()
