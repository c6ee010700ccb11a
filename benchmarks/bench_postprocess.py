"""Benchmark: what judging and writing a crowd's flight costs beside deciding it (issue 25, 4).

Run: PYTHONPATH=. .venv/bin/python benchmarks/bench_postprocess.py [N] [RADIUS_M]
(default the 1000-vehicle swap on a 150 m sphere, sim/sphere_swap.py's defaults, 0.1 s delay;
output kept in benchmarks/bench_postprocess.out.txt).

Flies the swap offline (``run_offline``: its ``timing.decide_s`` is the decide time), then
times, in the same process, what ``fleet-sim offline`` does after the flight
(sim/outputs.write_outputs): the metrics (``summarize``), summary.json, trajectory.csv and the
three figures, each alone. The target: all of them together at most 20 % of the decide time.
The metrics' and the CSV's first calls include numba's loading of sim/closepairs.py from its
cache (or its compilation, once per machine).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _header  # benchmarks/_header.py: the run's header and footer

from sim.metrics import summarize
from sim.offline import run_offline
from sim.outputs import figures_available, write_trajectory_csv
from sim.sphere_swap import sphere_swap


def main(n: int, radius_m: float) -> None:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"# {time.strftime('%Y-%m-%d %H:%M')}, main at {commit}, {platform.node()} "
          f"({os.cpu_count()} cores, shared), load {os.getloadavg()[0]:.1f}: "
          f"PYTHONPATH=. .venv/bin/python benchmarks/bench_postprocess.py {n} {radius_m:g}")
    s = sphere_swap(n, radius_m)
    result = run_offline(s)
    decide = result.timing.decide_s
    print(f"flight: {n} vehicles, {result.timing.steps} steps, decide {decide:.1f} s "
          f"({decide / result.timing.steps * 1e3:.1f} ms/step), wall {result.timing.wall_s:.1f} s")
    out = Path(tempfile.mkdtemp())
    track = result.track
    spent: dict[str, float] = {}
    t = time.perf_counter()
    summary = summarize(track, s.name, s.limits.d_safe_m, s.scenario.arrival_radius_m,
                        result.timing)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    spent["metrics + summary.json"] = time.perf_counter() - t
    t = time.perf_counter()
    write_trajectory_csv(track, out / "trajectory.csv")
    spent["trajectory.csv"] = time.perf_counter() - t
    if figures_available():
        from sim import figures

        for name, fn in (("obstacle_distance.png", figures.plot_obstacle_distance),
                         ("trajectories.png", figures.plot_trajectories)):
            t = time.perf_counter()
            fn(track, out / name, s.name)
            spent[name] = time.perf_counter() - t
        t = time.perf_counter()
        figures.plot_separation(track, out / "separation.png", s.name, s.limits.d_safe_m)
        spent["separation.png"] = time.perf_counter() - t
    total = sum(spent.values())
    for name, sec in spent.items():
        print(f"  {name:24s} {sec:7.2f} s  {100 * sec / decide:5.1f} % of decide")
    print(f"  {'all':24s} {total:7.2f} s  {100 * total / decide:5.1f} % of decide (target <= 20 %)")
    print(f"summary: collisions {summary['collisions']}, min separation "
          f"{summary['min_separation_m']:.2f} m, all arrived {summary['all_arrived']}; "
          f"csv {(out / 'trajectory.csv').stat().st_size / 1e6:.0f} MB")


if __name__ == "__main__":
    args = sys.argv[1:]
    run = _header.start()
    main(int(args[0]) if args else 1000, float(args[1]) if len(args) > 1 else 150.0)
    run.finish()
