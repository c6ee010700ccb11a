"""Benchmark: two formations of four fly routes live, retasked in flight (issue 21's target).

Each formation (emulator, real companions, secured bus) flies a 3-waypoint route in a line;
at the second waypoint it re-forms into a cross (``shape``); halfway to the third a ``goto``
moves its reference point; there it re-forms into a wedge; then ``return`` brings it back to
its start slots, where it lands (``on_return``). Every command goes through the same API as
``companion mission`` (``companion.mission_cli.send_command``).

Run:
  .venv/bin/python benchmarks/bench_routes_live.py [--out DIR] [--lead-s S]

Prints, per formation and leg, each member's closest distance to its slot (the slot computed
here from the waypoints and shapes, the assignment by the same solver), how far apart the
members' first states of each leg are, every command's answers, the ticks from a command's
effective time to the tick that flew it (``route_set`` in the companions' logs; median and
p99), collisions, the agreement of live.json and the load average.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

from companion.commands import Answer
from companion.mission_cli import fleet_target, open_commander, send_command
from companion.routes import assign_slots
from companion.scenario import load_scenario
from sim.runner import LiveRun, RunOptions

RADIUS_M = 1.5
LINE = [(0.0, -9.0, 0.0), (0.0, -3.0, 0.0), (0.0, 3.0, 0.0), (0.0, 9.0, 0.0)]
CROSS = [(6.0, 0.0, 0.0), (0.0, -6.0, 0.0), (0.0, 6.0, 0.0), (-6.0, 0.0, 0.0)]
WEDGE = [(4.0, -3.0, 0.0), (4.0, 3.0, 0.0), (-2.0, -9.0, 0.0), (-2.0, 9.0, 0.0)]
#: Formation -> (east offset of everything, member ids).
FORMATIONS = {"a": (0.0, [0, 1, 2, 3]), "b": (60.0, [4, 5, 6, 7])}
ROUTE = [(20.0, 0.0, -10.0), (40.0, 0.0, -10.0), (40.0, 25.0, -10.0)]
GOTO = (55.0, 12.0, -12.0)


def scenario_text() -> str:
    vehicles, routes = [], []
    for name, (east, ids) in FORMATIONS.items():
        for vid, slot in zip(ids, LINE):
            vehicles.append(f"[[vehicles]]\nid = {vid}\nformation = \"{name}\"\n"
                            f"start = [0.0, {east + slot[1]}, -10.0]\n")
        wps = ", ".join(f"{{ ned_m = [{n}, {e + east}, {d}], acceptance_radius_m = {RADIUS_M}"
                        f"{', hold_s = 1.0' if k == 1 else ''} }}"
                        for k, (n, e, d) in enumerate(ROUTE))
        routes.append(f"[[routes]]\nformation = \"{name}\"\nshape = {[list(s) for s in LINE]}\n"
                      f"waypoints = [{wps}]\n")
    return (f"[scenario]\nname = \"routes_live\"\nduration_s = 75.0\ndt_s = 0.05\n"
            f"comm_delay_s = 0.1\narrival_radius_m = {RADIUS_M}\nseed = 1\n\n"
            f"[limits]\nv_max = 6.0\naccel_max = [3.0, 3.0, 3.0]\ndetection_range_m = 200.0\n\n"
            + "\n".join(vehicles) + "\n" + "\n".join(routes))


class Operator:
    """One thread per formation: the commands at the waypoints and mid-leg."""

    def __init__(self, name: str, lead_s: float) -> None:
        self.name, self.lead_s = name, lead_s
        self.east, self.ids = FORMATIONS[name]
        self.answers: dict[str, list[Answer]] = {}
        self.seqs: dict[str, int] = {}
        self.error: BaseException | None = None
        self.thread: threading.Thread | None = None

    def start(self, run: LiveRun) -> None:
        self.thread = threading.Thread(target=self._fly, args=(run,), daemon=True)
        self.thread.start()

    def _wait(self, run: LiveRun, done, timeout_s: float) -> None:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with run._lock:
                latest = {s.id: s for s in run.states if s.id in self.ids}
            if len(latest) == len(self.ids) and all(done(s) for s in latest.values()):
                return
            time.sleep(0.05)
        raise TimeoutError(f"formation {self.name}: not reached in {timeout_s:g} s")

    def _send(self, commander, action: str, label: str, **kw) -> None:  # type: ignore[no-untyped-def]
        command, answers = send_command(commander, action, [self.name], self.lead_s, 3.0, **kw)
        self.answers[label], self.seqs[label] = answers, command.seq

    def _fly(self, run: LiveRun) -> None:
        try:
            target = fleet_target(run.fleet_file)
            commander = open_commander(target)
            try:
                self._wait(run, lambda s: s.route_id == 0 and s.waypoint == 1 and math.dist(
                    s.position_ned_m, s.target_ned_m) <= RADIUS_M, 40.0)
                self._send(commander, "shape", "cross", slots=CROSS)
                self._wait(run, lambda s: s.route_id == self.seqs["cross"] and s.waypoint == 1
                           and s.position_ned_m[1] >= self.east + 0.5 * ROUTE[2][1], 40.0)
                ref = target.references[self.name]
                goal = (GOTO[0], GOTO[1] + self.east, GOTO[2])
                self._send(commander, "goto", "goto", offset_ned_m=tuple(g - r for g, r in
                                                                 zip(goal, ref)))
                self._wait(run, lambda s: s.route_id == self.seqs["goto"] and math.dist(
                    s.position_ned_m, s.target_ned_m) <= RADIUS_M, 40.0)
                self._send(commander, "shape", "wedge", slots=WEDGE)
                self._wait(run, lambda s: s.route_id == self.seqs["wedge"]
                           and s.status == "arrived", 40.0)
                self._send(commander, "return", "return")
            finally:
                commander.close()
                commander.session.close()
        except BaseException as exc:  # noqa: BLE001  reported
            self.error = exc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--lead-s", type=float, default=1.0,
                        help="each command acts this long after it is sent (default 1.0)")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_routes_"))
    out.mkdir(parents=True, exist_ok=True)
    (out / "routes.toml").write_text(scenario_text())
    scenario = load_scenario(out / "routes.toml")
    operators = [Operator(name, args.lead_s) for name in FORMATIONS]
    run = LiveRun(scenario, out / "flight", RunOptions(
        schedule=[(0.5, op.start) for op in operators], hear_vehicles=True))
    started = time.monotonic()
    live = run.run()
    wall_s = time.monotonic() - started
    load = os.getloadavg()
    print(f"wall {wall_s:.1f} s, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; "
          f"collisions {live['collisions']}; agreement {live['live'].get('agreement')}")
    for op in operators:
        if op.thread is not None:
            op.thread.join(timeout=60.0)
        print(f"formation {op.name}: error {op.error!r}")
        for action, answers in op.answers.items():
            print(f"  {action}: " + "; ".join(a.line() for a in answers))
        if op.error is not None or "return" not in op.seqs:
            continue
        line = dict(zip(op.ids, LINE))
        cross = assign_slots(line, CROSS)
        wedge = assign_slots(cross, WEDGE)
        e = op.east
        starts = {v.id: v.start for v in scenario.vehicles if v.id in op.ids}
        centre = tuple(sum(p[k] for p in starts.values()) / 4 for k in range(3))
        home = {v: tuple(p[k] - centre[k] for k in range(3)) for v, p in starts.items()}
        wp = [(n, x + e, d) for n, x, d in ROUTE]
        goal = (GOTO[0], GOTO[1] + e, GOTO[2])
        legs = {"line wp0": ((0, 0), wp[0], line), "line wp1": ((0, 1), wp[1], line),
                "cross wp1": ((op.seqs["cross"], 0), wp[1], cross),
                "goto": ((op.seqs["goto"], 0), goal, cross),
                "wedge": ((op.seqs["wedge"], 0), goal, wedge),
                "return": ((op.seqs["return"], 0), centre, home)}
        worst = 0.0
        for leg, (key, ref, slots) in legs.items():
            gaps, firsts = [], []
            for v in op.ids:
                mine = [s for s in run.states if s.id == v and (s.route_id, s.waypoint) == key]
                if not mine:
                    gaps.append(math.inf)
                    continue
                slot = [ref[k] + slots[v][k] for k in range(3)]
                gaps.append(min(math.dist(s.position_ned_m, slot) for s in mine))
                firsts.append(mine[0].t_meas_s)
            worst = max(worst, *gaps)
            spread = max(firsts) - min(firsts) if firsts else math.nan
            print(f"  {leg:10s} closest to slot (m) {[round(g, 2) for g in gaps]}; "
                  f"first states within {spread:.3f} s")
        print(f"  worst closest distance {worst:.2f} m (acceptance radius {RADIUS_M} m)")
    ticks = []
    period = scenario.scenario.dt_s
    for log in sorted((out / "flight" / "logs").glob("companion_*.log")):
        effective: dict[int, float] = {}
        for text in log.read_text().splitlines():
            try:
                line = json.loads(text)
            except ValueError:
                continue
            if line.get("event") == "command_accepted":
                effective[line["seq"]] = line["t_effective_s"]
            elif line.get("event") == "route_set" and line["seq"] in effective:
                ticks.append((line["t"] - effective[line["seq"]]) / period)
    if ticks:
        ticks.sort()
        p99 = ticks[min(len(ticks) - 1, int(math.ceil(0.99 * len(ticks))) - 1)]
        print(f"effective time -> the tick that flew it: {len(ticks)} (command, vehicle) pairs, "
              f"median {statistics.median(ticks):.2f} ticks, p99 {p99:.2f}, max {ticks[-1]:.2f}")
    print(f"out: {out}")


if __name__ == "__main__":
    main()
