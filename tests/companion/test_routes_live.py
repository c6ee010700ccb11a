"""A route flown live (emulator, real companions, secured bus): three vehicles fly a
3-waypoint route in a line abreast, re-form into a wedge at the second waypoint on a
``companion mission shape`` command (slots assigned for the least travel), fly on to the third,
then ``return`` to their start slots and land (``on_return``). Every member must be within the
waypoint's acceptance radius of its slot at every waypoint, in order, with no collision, and
every vehicle must answer every command."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import pytest

from companion.commands import Answer
from companion.mission_cli import fleet_target, open_commander, send_command
from companion.routes import assign_slots
from companion.scenario import load_scenario
from sim.runner import LiveRun, RunOptions

pytestmark = pytest.mark.timeout(240)

RADIUS_M = 1.5
#: The commands act this long after they are sent, and their answers are awaited this long:
#: more than the CLI's 0.5 s and 1 s, since on this 2-core machine under a parallel load a
#: command was measured 0.8 s on its way (it must arrive before its effective time for every
#: member to switch on the same tick); the CLI's 1 s is tested in test_commands_live.py.
LEAD_S, ANSWER_S = 1.5, 3.0
LINE = [(0.0, -6.0, 0.0), (0.0, 0.0, 0.0), (0.0, 6.0, 0.0)]
WEDGE = [(4.0, 0.0, 0.0), (-2.0, -5.0, 0.0), (-2.0, 5.0, 0.0)]
WAYPOINTS = [(12.0, 0.0, -10.0), (12.0, 12.0, -10.0), (2.0, 12.0, -10.0)]
STARTS = [(0.0, -6.0, -10.0), (0.0, 0.0, -10.0), (0.0, 6.0, -10.0)]

SCENARIO = f"""
[scenario]
name = "route_live"
duration_s = 28.0
dt_s = 0.05
comm_delay_s = 0.1
arrival_radius_m = {RADIUS_M}
seed = 1

[limits]
v_max = 6.0
accel_max = [3.0, 3.0, 3.0]
detection_range_m = 200.0

{"".join(f'''
[[vehicles]]
id = {i}
start = {list(s)}
''' for i, s in enumerate(STARTS))}

[[routes]]
shape = {[list(s) for s in LINE]}
waypoints = [
  {{ ned_m = {list(WAYPOINTS[0])}, acceptance_radius_m = {RADIUS_M} }},
  {{ ned_m = {list(WAYPOINTS[1])}, acceptance_radius_m = {RADIUS_M}, hold_s = 2.0 }},
  {{ ned_m = {list(WAYPOINTS[2])}, acceptance_radius_m = {RADIUS_M} }},
]
"""


class Operator:
    """Sends the shape at the second waypoint and the return after the third."""

    def __init__(self) -> None:
        self.answers: dict[str, list[Answer]] = {}
        self.error: BaseException | None = None
        self.thread: threading.Thread | None = None

    def start(self, run: LiveRun) -> None:
        self.thread = threading.Thread(target=self._fly, args=(run,), daemon=True)
        self.thread.start()

    def _latest(self, run: LiveRun) -> dict[int, object]:
        with run._lock:
            return {s.id: s for s in run.states}

    def _wait(self, run: LiveRun, done, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            latest = self._latest(run)
            if len(latest) == 3 and all(done(s) for s in latest.values()):
                return True
            time.sleep(0.05)
        return False

    def _fly(self, run: LiveRun) -> None:
        try:
            commander = open_commander(fleet_target(run.fleet_file))
            try:
                at_second = self._wait(run, lambda s: s.route_id == 0 and s.waypoint == 1 and
                                       math.dist(s.position_ned_m, s.target_ned_m) <= RADIUS_M,
                                       25.0)
                assert at_second, "the formation never reached the second waypoint"
                self.answers["shape"] = send_command(commander, "shape", [], LEAD_S, ANSWER_S,
                                                      slots=WEDGE)[1]
                assert self._wait(run, lambda s: s.status == "arrived", 25.0), "no arrival"
                self.answers["return"] = send_command(commander, "return", [], LEAD_S,
                                                       ANSWER_S)[1]
            finally:
                commander.close()
                commander.session.close()
        except BaseException as exc:  # noqa: BLE001  reported by the test
            self.error = exc


def test_a_route_with_a_shape_change_and_a_return_flown_live(tmp_path: Path) -> None:
    started = time.monotonic()
    (tmp_path / "route.toml").write_text(SCENARIO)
    scenario = load_scenario(tmp_path / "route.toml")
    operator = Operator()
    out = tmp_path / "out"
    run = LiveRun(scenario, out, RunOptions(schedule=[(0.5, operator.start)],
                                            hear_vehicles=True))
    live = run.run()
    wall_s = time.monotonic() - started
    assert operator.thread is not None
    operator.thread.join(timeout=30.0)
    assert operator.error is None, repr(operator.error)
    for name, answers in operator.answers.items():
        assert [a.vehicle for a in answers if a.accepted] == [0, 1, 2], (name, [
            a.line() for a in answers])
    wedge = assign_slots(dict(enumerate(LINE)), WEDGE)
    centre = [sum(s[k] for s in STARTS) / 3 for k in range(3)]
    home = {i: tuple(s[k] - centre[k] for k in range(3)) for i, s in enumerate(STARTS)}
    seqs = [a[0].ack.seq for a in (operator.answers["shape"], operator.answers["return"])]
    # (route id, waypoint) as the members publish it -> where each member's slot is then,
    # computed here from the waypoints and shapes (the assignment by the same solver).
    legs = {(0, 0): (WAYPOINTS[0], dict(enumerate(LINE))),
            (0, 1): (WAYPOINTS[1], dict(enumerate(LINE))),
            (seqs[0], 0): (WAYPOINTS[1], wedge), (seqs[0], 1): (WAYPOINTS[2], wedge),
            (seqs[1], 0): (tuple(centre), home)}
    closest: dict[int, list[float]] = {}
    switched: dict[tuple[int, int], list[float]] = {}
    for i in range(3):
        states = [s for s in run.states if s.id == i and s.status in ("flying", "arrived",
                                                                       "landing")]
        closest[i] = []
        for key, (ref, slots) in legs.items():
            goal = [ref[k] + slots[i][k] for k in range(3)]
            mine = [s for s in states if (s.route_id, s.waypoint) == key]
            assert mine, (i, key)
            closest[i].append(round(min(math.dist(s.position_ned_m, goal) for s in mine), 2))
            switched.setdefault(key, []).append(mine[0].t_meas_s)
    names = ["line wp0", "line wp1", "wedge wp1", "wedge wp2", "return"]
    spread = {n: round(max(t) - min(t), 3) for n, t in zip(names, switched.values())}
    print(f"wall {wall_s:.1f} s; closest to each waypoint's slot (m): {closest}; first state "
          f"of each leg, spread over the members (s): {spread}")
    for i, gaps in closest.items():
        assert all(gap <= RADIUS_M for gap in gaps), (i, gaps)
    assert live["collisions"] == 0, json.dumps(live, indent=1)
    for i in range(3):  # back at the start slots, each landed (on_return = "land")
        after = [s.status for s in run.states if s.id == i and s.route_id == seqs[1]]
        assert "landing" in after and after[-1] in ("landing", "stopped"), (i, after[-5:])
