"""Benchmark: what an overloaded machine does to a live fleet's flight.

Run: PYTHONPATH=. .venv/bin/python benchmarks/bench_overload.py N LOAD [ROUNDS]

Flies ``bench_fleet.py``'s line abreast of N vehicles (16 per companion process, as
``bench_fleet.py``) while CPU hogs take LOAD of a core (1.5: two hogs at 75 % each, busy
in 100 ms cycles), and prints the ticks taken, the p99 tick latency, the collisions, the
minimum separation and the top speed any vehicle flew (its ``v_max`` is 6 m/s), per flight.
Why the top speed: a companion that falls behind leaves its vehicles on their last setpoint,
and what PX4 does with a late setpoint decides whether they run away. To compare two code
versions, run it from a worktree of each, alternating, with ``PYTHONPATH=.``.
"""

from __future__ import annotations

import csv
import math
import multiprocessing
import sys
import tempfile
import time
from pathlib import Path

from bench_fleet import Steal, line_abreast

from sim.runner import PACKED_VEHICLES_PER_PROCESS, RunOptions, run_live

CYCLE_S = 0.1


def _hog(duty: float) -> None:
    while True:
        start = time.perf_counter()
        while time.perf_counter() - start < CYCLE_S * duty:
            pass
        time.sleep(CYCLE_S * (1.0 - duty))


def fly(n: int, load: float) -> str:
    """One flight of ``n`` under ``load`` cores of hogs, as one line of text."""
    k = max(1, math.ceil(load))
    hogs = [multiprocessing.Process(target=_hog, args=(load / k,), daemon=True) for _ in range(k)]
    for hog in hogs:
        hog.start()
    steal = Steal()
    try:
        with tempfile.TemporaryDirectory() as out:
            result = run_live(line_abreast(n), Path(out),
                              RunOptions(vehicles_per_process=PACKED_VEHICLES_PER_PROCESS))
            live = result["live"]
            if not live["decisions_expected"]:
                return f"no flight: {result['faults']}"
            with (Path(out) / "trajectory.csv").open() as f:
                top_mps = max(math.hypot(float(r["vn_mps"]), float(r["ve_mps"]), float(r["vd_mps"]))
                              for r in csv.DictReader(f) if r["kind"] == "vehicle")
    finally:
        for hog in hogs:
            hog.terminate()
    stolen = steal.percent()
    return (f"ticks {live['decisions'] / live['decisions_expected']:.1%}, p99 "
            f"{live['latency_ms']['p99']:.0f} ms, collisions {result['collisions']}, min "
            f"separation {result['min_separation_m']:.2f} m, top speed {top_mps:.1f} m/s, arrived "
            f"{result['all_arrived']}, CPU stolen {'-' if stolen is None else f'{stolen:.0f} %'}")


def main(n: int, load: float, rounds: int) -> None:
    for r in range(1, rounds + 1):
        print(f"N {n}, load {load:.0%}, round {r}: {fly(n, load)}", flush=True)


if __name__ == "__main__":
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    main(int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]) if len(sys.argv) == 4 else 1)
