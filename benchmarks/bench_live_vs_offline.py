"""Benchmark: the spread of a live flight against the offline simulator, over repeated flights
(the bounds of ``tests/live_tolerances.py`` are set from it; issue 24, item 2).

Run:
  .venv/bin/python benchmarks/bench_live_vs_offline.py [SCENARIO] [--runs N] [--px4-sitl DIR]
      [--control KEY=VALUE ...]

Default: short_keeping, 5 runs on the emulator. ``--control`` sets ``[control]`` keys of every
companion (e.g. ``reference_reset_m=0.01`` flies setpoints pinned to the measured state, the
broken law the bounds must catch). Prints one line per flight (arrival and path against
offline, per vehicle the worst; clearance; separation; load average) and the spread.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from companion.scenario import load_scenario
from sim.metrics import summarize
from sim.offline import run_offline
from sim.runner import RunOptions, run_live

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="short_keeping")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--px4-sitl", type=Path, default=None)
    parser.add_argument("--control", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    control = {k: float(v) for k, v in (c.split("=", 1) for c in args.control)}
    scenario = load_scenario(ROOT / "config" / "scenarios" / f"{args.scenario}.toml")
    off = summarize(run_offline(scenario).track, scenario.name, scenario.limits.d_safe_m,
                    scenario.scenario.arrival_radius_m)
    print(f"# {args.scenario} on {'PX4 SITL' if args.px4_sitl else 'the emulator'}, "
          f"control {control or 'defaults'}; offline clearance "
          f"{off['min_obstacle_clearance_m']:.2f} m, separation {off['min_separation_m']}")
    late_all, path_all = [], []
    for run in range(args.runs):
        load = os.getloadavg()[0]
        with tempfile.TemporaryDirectory() as out:
            live = run_live(scenario, Path(out), RunOptions(control=control,
                                                            px4_sitl=args.px4_sitl))
        late = [(live["vehicles"][v]["arrival_time_s"] or float("inf")) - o["arrival_time_s"]
                for v, o in off["vehicles"].items()]
        path = [live["vehicles"][v]["path_length_m"] / o["path_length_m"] - 1.0
                for v, o in off["vehicles"].items()]
        late_all += late
        path_all += path
        print(f"run {run + 1}: load {load:.1f}, collisions {live['collisions']}, arrival "
              f"{min(late):+.2f}..{max(late):+.2f} s, path {100 * min(path):+.1f}..{100 * max(path):+.1f} %, "
              f"clearance {live['min_obstacle_clearance_m']}, separation {live['min_separation_m']}",
              flush=True)
    print(f"spread over {args.runs} runs: arrival {min(late_all):+.2f}..{max(late_all):+.2f} s, "
          f"path {100 * min(path_all):+.1f}..{100 * max(path_all):+.1f} %")


if __name__ == "__main__":
    main()
