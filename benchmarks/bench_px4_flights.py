"""Benchmark: the scenarios flown live on real PX4 SITL and on the emulator, against the offline
simulator (issue 26, item 4): path, arrival, obstacle clearance and separation, per backend.

Run:
  .venv/bin/python benchmarks/bench_px4_flights.py [SCENARIO ...] [--backend px4-sitl|emulator ...]
      [--extra-time-s NAME=S ...]

Defaults: px4_crossing, short_keeping, crossing, paper_keeping on both backends; paper_keeping
gets 35 s beyond its duration (PX4's SIH quadcopter tops out near 10 m/s, the scenario plans 20).
The PX4 folder: ``$PX4_SITL_DIR``, else ``../shared/px4-sitl``. Prints one Markdown table, with
the commit, the machine's cores and CPU model, and the load average at the start of each flight:
flights share the machine with whatever else runs, and a starved PX4 runs its lockstep clock slow.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import tempfile
from pathlib import Path

from companion.scenario import load_scenario
from sim.metrics import summarize
from sim.offline import run_offline
from sim.px4sitl import find_px4_sitl
from sim.runner import RunOptions, run_live

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["px4_crossing", "short_keeping", "crossing", "paper_keeping"]
EXTRA_S = {"paper_keeping": 35.0}


def _machine() -> str:
    model = next((line.split(":", 1)[1].strip() for line in
                  Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name")),
                 platform.processor())
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    return f"commit {commit}, {os.cpu_count()} cores, {model}"


def _fly(name: str, backend: str, extra_s: float, px4_dir: Path | None) -> str:
    scenario = load_scenario(ROOT / "config" / "scenarios" / f"{name}.toml")
    offline = summarize(run_offline(scenario).track, scenario.name, scenario.limits.d_safe_m,
                        scenario.scenario.arrival_radius_m)
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as out:
        live = run_live(scenario, Path(out), RunOptions(
            px4_sitl=px4_dir if backend == "px4-sitl" else None, extra_time_s=extra_s))
    paths = [live["vehicles"][v]["path_length_m"] / o["path_length_m"] - 1.0
             for v, o in offline["vehicles"].items()]
    late = [live["vehicles"][v]["arrival_time_s"] - o["arrival_time_s"]
            for v, o in offline["vehicles"].items()
            if live["vehicles"][v]["arrival_time_s"] is not None]
    arrived = sum(1 for v in live["vehicles"].values() if v["arrived"])

    def num(x: float | None, fmt: str = "{:.2f}") -> str:
        return "-" if x is None else fmt.format(x)

    stats = live["live"]
    ticks = stats["decisions"] / stats["decisions_expected"] if stats["decisions_expected"] else None
    return (f"| {name} | {backend} | {load:.1f} | {live['collisions']} | "
            f"{arrived}/{len(live['vehicles'])} | "
            f"{num(min(late) if late else None, '{:+.2f}')} .. {num(max(late) if late else None, '{:+.2f}')} | "
            f"{100 * min(paths):+.1f} .. {100 * max(paths):+.1f} % | "
            f"{num(live['min_obstacle_clearance_m'])} ({num(offline['min_obstacle_clearance_m'])}) | "
            f"{num(live['min_separation_m'])} ({num(offline['min_separation_m'])}) | "
            f"{num(100 * ticks if ticks else None, '{:.1f}')} % | {extra_s:g} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", default=SCENARIOS)
    parser.add_argument("--backend", action="append", choices=["px4-sitl", "emulator"])
    parser.add_argument("--extra-time-s", action="append", default=[], metavar="NAME=S",
                        help="fly scenario NAME S seconds beyond its duration (default: "
                             + ", ".join(f"{k}={v:g}" for k, v in EXTRA_S.items()) + ")")
    args = parser.parse_args()
    extra_s = dict(EXTRA_S)
    for given in args.extra_time_s:
        name, _, seconds = given.partition("=")
        try:
            extra_s[name] = float(seconds)
        except ValueError:
            parser.error(f"--extra-time-s {given}: give NAME=SECONDS")
    backends = args.backend or ["px4-sitl", "emulator"]
    px4_dir = (find_px4_sitl(os.environ.get("PX4_SITL_DIR") or ROOT.parent / "shared" / "px4-sitl")
               if "px4-sitl" in backends else None)
    print(f"# bench_px4_flights: {_machine()}")
    print("| scenario | backend | load avg | collisions | arrived | arrival vs offline (s) | "
          "path vs offline | clearance m (offline) | separation m (offline) | ticks taken | "
          "extra time s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.scenarios:
        for backend in backends:
            print(_fly(name, backend, extra_s.get(name, 0.0), px4_dir), flush=True)


if __name__ == "__main__":
    main()
