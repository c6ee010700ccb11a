"""Benchmark: how many vehicles this machine flies at 20 Hz (real processes, emulated PX4s).

Run: .venv/bin/python benchmarks/bench_fleet.py [--insecure] [--vehicles-per-process K] [N ...]
     (default 5 8 10 12 15; K: ``fleet-sim run``'s default, vehicles per companion process;
     ``--insecure``: a plain bus, one session per process; default: secured as ``fleet-sim
     run``, a session per vehicle to publish on and one per process to receive on)

For each N, a line-abreast formation (6 m apart) flies 60 m north at 10 m altitude through one
crossing obstacle under ``fleet-sim run`` (one emulator process, N companion processes, the
obstacle publisher, a Zenoh router). Printed per N: decisions taken / expected at 20 Hz, tick
latency (own telemetry received -> setpoint sent) median and p99, core compute p99, collisions,
the agreement observed across processes (member ticks of a group flying the group's common
acceleration), the ticks flown on individual avoidance, and the plan rows a member had to
compute itself per tick (not received in time), the load before the flight and the CPU time
the hypervisor took from this machine during it (``/proc/stat``'s steal).
A fleet "fits" while it takes >= 99 % of its ticks and its p99 latency stays under one period.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import _header  # benchmarks/_header.py: the run's header and footer

from companion.scenario import Limits, ObstacleSpec, Scenario, ScenarioInfo, VehicleSpec
from sim.runner import PACKED_VEHICLES_PER_PROCESS, RunOptions, run_live


class Steal:
    """The share of this machine's CPU time its hypervisor took (``/proc/stat``'s steal) while
    a flight ran: on a shared host under load it was 0 % one hour and 45 % the next, which no
    benchmark of ours can tell from its own code getting slower. None where not reported."""

    def __init__(self) -> None:
        self.start = self._read()

    @staticmethod
    def _read() -> list[int] | None:
        try:
            with open("/proc/stat") as f:
                return [int(x) for x in f.readline().split()[1:]]
        except (OSError, ValueError):
            return None

    def percent(self) -> float | None:
        end = self._read()
        if self.start is None or end is None or len(end) < 8:
            return None
        delta = [b - a for a, b in zip(self.start, end)]
        return 100.0 * delta[7] / max(sum(delta), 1)


def line_abreast(n: int) -> Scenario:
    east = [6.0 * (i - (n - 1) / 2) for i in range(n)]
    return Scenario(
        scenario=ScenarioInfo(name=f"bench_{n}", duration_s=20.0, dt_s=0.05, comm_delay_s=0.1,
                              strategy="keep"),
        limits=Limits(v_max=6.0, detection_range_m=100.0),
        vehicles=[VehicleSpec(id=i, start=(0.0, e, -10.0), target=(60.0, e, -10.0))
                  for i, e in enumerate(east)],
        obstacles=[ObstacleSpec(id="crossing", radius_m=4.0, start=(30.0, 40.0, -10.0),
                                velocity=(0.0, -4.0, 0.0))])


def main(counts: list[int], per_process: int = PACKED_VEHICLES_PER_PROCESS,
         insecure: bool = False) -> None:
    print(f"vehicles per companion process: {per_process}, bus: {'plain' if insecure else 'secured'}")
    print(" N  ticks taken  latency median  latency p99  compute p99  collisions  arrived"
          "  agreement  individual  rows recomputed  load before  CPU stolen")
    for n in counts:
        load = os.getloadavg()[0]  # something else running would make the numbers worse
        steal = Steal()
        with tempfile.TemporaryDirectory() as out:
            result = run_live(line_abreast(n), Path(out),
                              RunOptions(vehicles_per_process=per_process, insecure=insecure))
        live = result["live"]
        stolen = steal.percent()
        stolen_text = "-" if stolen is None else f"{stolen:.0f} %"
        if not live["decisions_expected"]:
            print(f"{n:2d}  no flight: {result['faults']}, CPU stolen {stolen_text}", flush=True)
            continue
        taken = live["decisions"] / live["decisions_expected"]
        agreed = live["agreement"]["fraction"]
        individual = live["basis"]["individual"] / max(live["decisions"], 1)
        recomputed = live["rows_recomputed"] / max(live["decisions"], 1)
        print(f"{n:2d}  {taken:10.1%}  {live['latency_ms']['median']:11.1f} ms"
              f"  {live['latency_ms']['p99']:8.1f} ms  {live['compute_ms']['p99']:8.1f} ms"
              f"  {result['collisions']:10d}  {result['all_arrived']!s:7}"
              f"  {'-' if agreed is None else f'{agreed:.2%}':>9}  {individual:10.1%}"
              f"  {recomputed:9.2f}/tick  {load:5.2f}  {stolen_text:>10}", flush=True)


if __name__ == "__main__":
    args = sys.argv[1:]
    k = PACKED_VEHICLES_PER_PROCESS
    plain = args[:1] == ["--insecure"]
    args = args[1:] if plain else args
    if args[:1] == ["--vehicles-per-process"]:
        k, args = int(args[1]), args[2:]
    run = _header.start()
    main([int(a) for a in args] or [5, 8, 10, 12, 15], k, plain)
    run.finish()
