"""Routes (companion/routes.py): the TOML keys in scenarios and fleet files, the progress the
members agree on, slot assignment for a new shape, the refusals of bad routes and shapes, and
a route flown offline."""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

import numpy as np
import pytest

from companion.avoidance import FormationState, Spheres
from companion.commands import CommandBook
from companion.config import ConfigError, load_config
from companion.fleetview import Snapshot
from companion.routes import (
    FormationRoute,
    Route,
    RouteError,
    RouteProgress,
    assign_slots,
    build_route,
    load_route_file,
    load_shape_file,
    retarget,
    waypoint_row,
)
from companion.scenario import ScenarioError, WaypointSpec, load_scenario, save_scenario
from companion.schema import SCHEMA_VERSION, MissionCommand
from sim.offline import run_offline

SCENARIO = """
[scenario]
name = "route3"
duration_s = 45.0
dt_s = 0.1
comm_delay_s = 0.1
arrival_radius_m = 1.0

[limits]
v_max = 6.0

[[vehicles]]
id = 0
start = [0.0, 0.0, -10.0]
[[vehicles]]
id = 1
start = [0.0, 6.0, -10.0]
[[vehicles]]
id = 2
start = [0.0, -6.0, -10.0]

[[routes]]
shape = [[0.0, 0.0, 0.0], [0.0, 6.0, 0.0], [0.0, -6.0, 0.0]]
waypoints = [
  { ned_m = [30.0, 0.0, -10.0], hold_s = 2.0 },
  { ned_m = [30.0, 30.0, -12.0], speed_mps = 3.0, acceptance_radius_m = 1.5 },
  { ned_m = [0.0, 30.0, -10.0] },
]
"""
SLOTS = np.array([[0.0, 0.0, 0.0], [0.0, 6.0, 0.0], [0.0, -6.0, 0.0]])
WAYPOINTS = [(30.0, 0.0, -10.0), (30.0, 30.0, -12.0), (0.0, 30.0, -10.0)]


def _scenario(tmp_path: Path, body: str = SCENARIO) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(body)
    return path


def test_a_route_sets_the_targets_and_reads_back_the_same(tmp_path: Path) -> None:
    s = load_scenario(_scenario(tmp_path))
    assert [v.target for v in s.vehicles] == [(0.0, 30.0, -10.0), (0.0, 36.0, -10.0),
                                              (0.0, 24.0, -10.0)]
    save_scenario(s, tmp_path / "back.toml")
    assert load_scenario(tmp_path / "back.toml") == s


@pytest.mark.parametrize("change, why", [
    ("{ ned_m = [0.0, 30.0, -10.0] }", None),
    ("{ ned_m = [0.0, nan, -10.0] }", "Expected `float`"),
    ("{ ned_m = [0.0, 30.0, 1.0] }", "on or under the ground"),
    ("{ ned_m = [0.0, 30.0, -1.0] }", "below the floor"),  # the default 2 m floor
])
def test_bad_waypoints_are_refused_naming_the_route(tmp_path: Path, change: str,
                                                    why: str | None) -> None:
    body = SCENARIO.replace("{ ned_m = [0.0, 30.0, -10.0] }", change)
    if why is None:
        load_scenario(_scenario(tmp_path, body))
        return
    with pytest.raises(ScenarioError, match=why) as err:
        load_scenario(_scenario(tmp_path, body))
    assert "routes" in str(err.value)


def test_bad_shapes_and_formations_are_refused(tmp_path: Path) -> None:
    few = SCENARIO.replace("[0.0, 6.0, 0.0], [0.0, -6.0, 0.0]]", "[0.0, 6.0, 0.0]]")
    with pytest.raises(ScenarioError, match="2 slots for the 3 members"):
        load_scenario(_scenario(tmp_path, few))
    other = SCENARIO.replace("[[routes]]\n", '[[routes]]\nformation = "nope"\n')
    with pytest.raises(ScenarioError, match="no vehicle flies in formation 'nope'"):
        load_scenario(_scenario(tmp_path, other))
    no_target = SCENARIO[:SCENARIO.index("[[routes]]")]
    with pytest.raises(ScenarioError, match="target: needed"):
        load_scenario(_scenario(tmp_path, no_target))


def test_without_a_route_the_targets_are_a_one_leg_route_about_their_centroid() -> None:
    targets = {0: (10.0, 0.1, -10.0), 1: (10.0, 10.3, -10.0), 2: (20.0, 0.0, -13.0)}
    r = build_route(None, [2, 0, 1], targets, {})
    assert r.members == (0, 1, 2) and len(r.waypoints) == 1
    centre = np.mean(list(targets.values()), axis=0)
    assert np.allclose(r.reference(0), centre)
    assert np.allclose(np.array(r.reference(0)) + r.slots[1], targets[1])
    assert all(r.target(0, v) == targets[v] for v in targets)  # exactly as given


def test_members_advance_together_after_the_hold_and_only_forwards() -> None:
    route = Route((0, 1), (WaypointSpec((10.0, 0.0, -10.0), hold_s=1.0),
                           WaypointSpec((20.0, 0.0, -10.0))), {0: (0.0, 0.0, 0.0),
                                                                1: (0.0, 5.0, 0.0)})
    p = RouteProgress(route)
    near = np.array([[10.5, 0.0, -10.0], [10.0, 5.5, -10.0]])
    far = np.array([[10.5, 0.0, -10.0], [10.0, 7.5, -10.0]])  # member 1 outside 2 m
    assert not p.observe(0.0, [0, 1], far, 2.0) and p.index == 0
    assert not p.observe(1.0, [0, 1], near, 2.0)  # all there: the hold starts
    assert not p.observe(1.9, [0, 1], near, 2.0)
    assert p.observe(2.0, [0, 1], near, 2.0) and p.index == 1 and p.at_last
    assert not p.observe(3.0, [0, 1], np.array([[20.0, 0, -10], [20, 5, -10]]), 2.0)
    q = RouteProgress(route)
    assert not q.merge([(7, 1)]) and q.index == 0  # another route's key: not this one
    assert q.merge([(0, 0), (0, 1)]) and q.index == 1
    assert not q.merge([(0, 0)]) and q.index == 1  # never back


def test_a_new_shape_is_assigned_for_the_least_total_travel() -> None:
    rng = np.random.default_rng(3)
    for _ in range(8):
        current = {v: tuple(rng.uniform(-10, 10, 3)) for v in (3, 5, 8, 9)}
        slots = [tuple(rng.uniform(-10, 10, 3)) for _ in range(5)]
        got = assign_slots(current, slots)
        cost = sum(np.linalg.norm(np.subtract(current[v], got[v])) for v in current)
        best = min(sum(np.linalg.norm(np.subtract(current[v], slots[j]))
                       for v, j in zip(current, perm))
                   for perm in itertools.permutations(range(5), 4))
        assert cost == pytest.approx(best) and len(set(got.values())) == 4
    with pytest.raises(RouteError, match="2 slots for 3 members"):
        assign_slots({0: (0, 0, 0), 1: (1, 0, 0), 2: (2, 0, 0)}, [(0, 0, 0), (1, 1, 0)])


def _snap(targets: np.ndarray) -> Snapshot:
    state = FormationState(np.zeros((2, 3)), np.zeros((2, 3)), targets, np.zeros(2))
    return Snapshot(1.0, [0, 1], state, [], Spheres.empty(), Spheres.empty())


def test_the_snapshot_is_decided_with_every_target_from_the_agreed_progress() -> None:
    route = Route((0, 1), (WaypointSpec((10.0, 0.0, -10.0)), WaypointSpec((20.0, 0.0, -10.0))),
                  {0: (0.0, 0.0, 0.0), 1: (0.0, 5.0, 0.0)})
    p = RouteProgress(route)
    mixed = _snap(np.array([[10.0, 0.0, -10.0], [20.0, 5.0, -10.0]]))  # 1 published wp 1
    agreed = retarget(mixed, p)
    assert agreed.state.target_ned_m.tolist() == [[10.0, 0.0, -10.0], [10.0, 5.0, -10.0]]
    assert retarget(mixed, p) is agreed  # one object per process: shared combinations
    assert mixed.state.target_ned_m[1, 0] == 20.0  # the view's snapshot is not written into
    assert retarget(agreed, p) is agreed


def _flat(rows: object) -> tuple[float, ...]:
    """Waypoint or slot rows as the wire carries them (flat); flat ones as they are."""
    items = tuple(rows)  # type: ignore[call-overload]
    return tuple(float(x) for row in items for x in row) if items and isinstance(items[0], tuple) \
        else items


def _command(action: str, seq: int = 10, **kw: object) -> MissionCommand:
    now = time.time()
    for key in ("waypoints", "slots"):
        if key in kw:
            kw[key] = _flat(kw[key])
    return MissionCommand(SCHEMA_VERSION, seq, action, now + 0.5, (), now, **kw)  # type: ignore[arg-type]


def _formation_route() -> FormationRoute:
    route = Route((0, 1, 2), (WaypointSpec((10.0, 0.0, -10.0)),),
                  {0: (0.0, 0.0, 0.0), 1: (0.0, 5.0, 0.0), 2: (0.0, -5.0, 0.0)})
    return FormationRoute(route, {0: (0.0, 0.0, -5.0), 1: (0.0, 5.0, -5.0)}, 2.0, None)


def test_bad_route_and_shape_commands_are_refused_by_every_member_alike() -> None:
    fr = _formation_route()
    nan = _command("route", waypoints=((5.0, float("nan"), -10.0, 0.0, 0.0, 0.0),))
    assert "not finite" in fr.problems(nan)[0]
    under = _command("route", waypoints=((5.0, 0.0, -10.0, 0, 0, 0), (9.0, 0.0, 0.5, 0, 0, 0)))
    assert any("waypoint 1" in w and "under the ground" in w for w in fr.problems(under))
    low = _command("route", waypoints=((5.0, 0.0, -1.0, 0, 0, 0),))
    assert any("below the floor" in w for w in fr.problems(low))
    assert "no waypoints" in fr.problems(_command("route"))[0]
    torn = _command("route", waypoints=(5.0, 0.0, -10.0, 0.0, 0.0, 0.0, 7.0))  # 7 numbers
    assert "not whole rows of 6" in fr.problems(torn)[0]
    assert "not whole rows of 3" in fr.problems(_command("shape", slots=(1.0, 2.0)))[0]
    few = _command("shape", 11, slots=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)))
    assert "2 slots for 3 members" in fr.problems(few)[0]
    assert "no start" in fr.problems(_command("return"))[0]  # vehicle 2 has none
    good = _command("route", waypoints=((5.0, 0.0, -10.0, 2.0, 1.0, 1.5),))
    assert fr.problems(good) == []
    book = CommandBook(0, "", {0: "", 1: "", 2: ""}, (10.0, 0.0, -10.0),
                       retask_problems=fr.problems)
    ok, why = book.receive(under, "flying", True, time.time())
    assert not ok and "under the ground" in why and book.pending is None
    ok, why = book.receive(few, "flying", True, time.time())
    assert not ok and "slots for 3 members" in why and book.pending is None
    assert fr.route.route_id == 0  # nothing changed
    assert book.receive(_command("route", 20, waypoints=good.waypoints), "flying", True,
                        time.time())[0]


def test_retasks_keep_or_reassign_the_shape() -> None:
    fr = _formation_route()
    r = fr.apply(_command("route", 11, waypoints=((5.0, 0.0, -10.0, 2.0, 1.0, 1.5),
                                                  (5.0, 9.0, -10.0, 0, 0, 0))))
    assert r.route_id == 11 and fr.progress.index == 0 and r.slots == fr.planned.slots
    assert r.waypoints[0] == WaypointSpec((5.0, 0.0, -10.0), 2.0, 1.0, 1.5)
    assert r.waypoints[1].speed_mps is None and r.waypoints[1].acceptance_radius_m is None
    fr.progress.index = 1
    line = ((0.0, 0.0, 0.0), (0.0, -4.0, 0.0), (0.0, 4.0, 0.0), (0.0, 8.0, 0.0))
    s = fr.apply(_command("shape", 12, slots=line))
    assert s.waypoints == r.waypoints[1:]  # from the waypoint it was flying to
    assert s.slots == {0: (0.0, 0.0, 0.0), 1: (0.0, 4.0, 0.0), 2: (0.0, -4.0, 0.0)}
    g = fr.apply(_command("goto", 13, offset_ned_m=(1.0, 2.0, -3.0)))
    assert g.reference(0) == (11.0, 2.0, -13.0) and g.slots == s.slots


def test_route_and_shape_files(tmp_path: Path) -> None:
    toml = tmp_path / "r.toml"
    toml.write_text("[[waypoints]]\nned_m = [1.0, 2.0, -10.0]\nhold_s = 3.0\n")
    assert load_route_file(toml, (47.0, 8.0, 400.0)) == [WaypointSpec((1.0, 2.0, -10.0),
                                                                      hold_s=3.0)]
    toml.write_text("[[waypoints]]\nned_m = [1.0, nan, -10.0]\n")
    with pytest.raises(RouteError, match="finite"):
        load_route_file(toml, (47.0, 8.0, 400.0))
    item = {"type": "SimpleItem", "command": 16, "frame": 3,
            "params": [2, 1.5, 0, None, 47.0001, 8.0, 12]}
    plan = tmp_path / "m.plan"
    plan.write_text(json.dumps({"fileType": "Plan", "mission": {"items": [item]}}))
    (w,) = load_route_file(plan, (47.0, 8.0, 400.0))
    assert w.ned_m[0] == pytest.approx(11.12, abs=0.01) and abs(w.ned_m[1]) < 1e-9
    assert w.ned_m[2] == -12.0 and w.hold_s == 2.0 and w.acceptance_radius_m == 1.5
    jump = {**item, "command": 177}
    plan.write_text(json.dumps({"mission": {"items": [item, jump]}}))
    with pytest.raises(RouteError, match="command 177 .* whole plan is refused"):
        load_route_file(plan, (47.0, 8.0, 400.0))
    # QGroundControl's first item is a takeoff: passed over (the formation flies already); a
    # later one, or a takeoff alone, is refused.
    takeoff = {**item, "command": 22, "params": [0, 0, 0, None, 47.0, 8.0, 10]}
    plan.write_text(json.dumps({"mission": {"items": [takeoff, item]}}))
    assert load_route_file(plan, (47.0, 8.0, 400.0)) == [w]
    for items, why in (([item, takeoff], "command 22"), ([takeoff], "no waypoint after the takeoff")):
        plan.write_text(json.dumps({"mission": {"items": items}}))
        with pytest.raises(RouteError, match=why):
            load_route_file(plan, (47.0, 8.0, 400.0))
    shape = tmp_path / "s.toml"
    shape.write_text("slots = [[0.0, 0.0, 0.0], [0.0, 5.0, 0.0]]\n")
    assert load_shape_file(shape) == [(0.0, 0.0, 0.0), (0.0, 5.0, 0.0)]
    assert waypoint_row(w) == (*w.ned_m, 0.0, 2.0, 1.5)


FLEET = """
[fleet]
name = "f"
[zenoh]
insecure = true
[[vehicles]]
id = 0
start = [0.0, 0.0, -10.0]
formation = "a"
[[vehicles]]
id = 1
start = [0.0, 6.0, -10.0]
formation = "a"
[[vehicles]]
id = 2
target = [50.0, 50.0, -10.0]
[[routes]]
formation = "a"
waypoints = [{ ned_m = [20.0, 0.0, -10.0] }, { ned_m = [20.0, 20.0, -10.0], hold_s = 1.0 }]
"""


def test_a_fleet_file_route_gives_each_member_the_whole_route(tmp_path: Path) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET)
    c = load_config(path, 1)
    assert c.slots == {0: (0.0, -3.0, 0.0), 1: (0.0, 3.0, 0.0)}  # the starts' shape
    assert c.target == (20.0, 23.0, -10.0) and len(c.waypoints) == 2
    assert c.member_starts == {0: (0.0, 0.0, -10.0), 1: (0.0, 6.0, -10.0)}
    assert load_config(path, 2).target == (50.0, 50.0, -10.0)  # no route: its target
    path.write_text(FLEET.replace('formation = "a"\nwaypoints', 'formation = "b"\nwaypoints'))
    with pytest.raises(ConfigError, match="no vehicle flies in formation 'b'"):
        load_config(path, 0)


def test_a_route_flown_offline_reaches_every_waypoint_together(tmp_path: Path) -> None:
    s = load_scenario(_scenario(tmp_path))
    track = run_offline(s).track
    pos, t = track.vehicle_ned_m, track.t_s
    reached = []
    for k, (w, radius) in enumerate(zip(WAYPOINTS, (1.0, 1.5, 1.0))):
        gap = np.linalg.norm(pos - (np.array(w) + SLOTS)[None], axis=2).max(axis=1)
        inside = np.flatnonzero(gap <= radius)
        assert inside.size, f"waypoint {k}: closest {gap.min():.2f} m"
        reached.append(t[inside[0]])
    assert reached == sorted(reached)
    # The hold at waypoint 0: every member stays within its radius 2 s.
    gap0 = np.linalg.norm(pos - (np.array(WAYPOINTS[0]) + SLOTS)[None], axis=2).max(axis=1)
    assert np.all(gap0[(t >= reached[0]) & (t <= reached[0] + 1.9)] <= 1.0)
    # The second leg is flown at its 3 m/s.
    speed = np.linalg.norm(track.vehicle_vel_ned_mps, axis=2).max(axis=1)
    leg = (t > reached[0] + 2.5) & (t < reached[1])
    assert speed[leg].max() <= 3.0 + 1e-9 and speed[t < reached[0]].max() > 5.0
    separation = min(np.linalg.norm(pos[:, i] - pos[:, j], axis=1).min()
                     for i, j in itertools.combinations(range(3), 2))
    assert separation > 2.0


def test_the_cli_refuses_bad_files_before_sending(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from companion import cli

    fleet = tmp_path / "fleet.toml"
    fleet.write_text(FLEET + '[operator]\nzenoh = { connect = ["tcp/127.0.0.1:9"] }\n')
    config = ["--config", str(fleet)]
    shape = tmp_path / "shape.toml"
    shape.write_text("slots = [[0.0, 0.0, 0.0]]\n")
    route = tmp_path / "route.toml"
    route.write_text("[[waypoints]]\nned_m = [1.0, nan, -10.0]\n")
    # nothing is sent: a bus at tcp/127.0.0.1:9 could not be joined, which would say so
    assert cli.main(["mission", "shape", str(shape), *config, "--formation", "a"]) == 2
    assert "1 slots for the 2 members [0, 1]" in capsys.readouterr().err
    assert cli.main(["mission", "route", str(route), *config, "--formation", "a"]) == 2
    assert "finite" in capsys.readouterr().err
    assert cli.main(["mission", "route", str(route), *config]) == 2  # two formations: which?
    assert "give --formation" in capsys.readouterr().err
    assert cli.main(["mission", "shape", str(shape), *config, "--formation", "zz"]) == 2
    assert "not a formation" in capsys.readouterr().err
    assert cli.main(["mission", "return", "x", *config]) == 2
    assert "takes no point or file" in capsys.readouterr().err


def test_hold_s_holds_the_fleet_after_the_scenario() -> None:
    from sim.cli import _hold_options

    assert _hold_options(0.0, 20.0) == {}
    options = _hold_options(30.0, 20.0)
    assert options["extra_time_s"] == 30.0 and options["mission"] == {"on_arrival": "hold"}
    ((at_s, _),) = options["schedule"]  # type: ignore[misc]
    assert at_s == 20.0  # when the scenario's duration ends (scenario seconds from the go)


DAEMON_FLEET = """
[fleet]
name = "f"
[zenoh]
insecure = true
[control]
rate_hz = 20.0
[[vehicles]]
id = 0
start = [0.0, 0.0, -10.0]
[[vehicles]]
id = 1
start = [0.0, 6.0, -10.0]
[[routes]]
waypoints = [{ ned_m = [0.0, 3.0, -10.0] }, { ned_m = [20.0, 3.0, -10.0] }]
"""


class _Link:
    def __init__(self) -> None:
        self.own = None
        self.mode, self.armed = "OFFBOARD", True
        self.calls: list[str] = []

    async def set_setpoint(self, *_: object) -> None:
        pass

    async def stop_offboard(self) -> None:
        self.calls.append("stop_offboard")

    async def land(self) -> None:
        self.calls.append("land")


class _Bus:
    def __init__(self, fleet: str) -> None:
        import logging

        from companion.keys import Keys
        from companion.logs import RateLimited

        self.keys = Keys(fleet)
        self.puts: list[tuple[str, object]] = []
        self.bad = RateLimited(logging.getLogger("test.bus"), "bus_bad_payload")

    def put(self, key: str, payload: object) -> None:
        self.puts.append((key, payload))

    def last(self, kind: type) -> object:
        return next(p for _, p in reversed(self.puts) if isinstance(p, kind))


async def test_a_daemon_advances_with_its_mate_and_retasks_on_commands(tmp_path: Path) -> None:
    import asyncio

    from companion.daemon import Daemon
    from companion.link import FrameMap, OwnState
    from companion.schema import CommandAck, VehicleState

    path = tmp_path / "fleet.toml"
    path.write_text(DAEMON_FLEET)
    d = Daemon(load_config(path, 0))
    link, bus = _Link(), _Bus("f")
    d.link, d.bus = link, bus  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    d.streaming, d.phase, d.t0_s = True, "flying", time.time() - 1.0
    assert d.cfg.target == (0.0, 0.0, -10.0)  # waypoint 0 plus its slot (0, -3, 0)

    async def tick(own: tuple[float, float, float], mate: tuple[float, float, float]) -> None:
        now = time.time()
        d.view.add_state(VehicleState(SCHEMA_VERSION, 1, now - 0.06, mate, (0.0,) * 3, (0.0,) * 3,
                                      mate, 1, "OFFBOARD", True, 0, "flying"), now)
        link.own = OwnState(now, np.array(own), np.zeros(3))
        await d._tick()
        await asyncio.sleep(0.05)

    for _ in range(6):  # both in their slots at waypoint 0: the formation goes on together
        await tick((0.0, 0.0, -10.0), (0.0, 6.0, -10.0))
    assert d.route.progress.index == 1 and d.cfg.target == (20.0, 0.0, -10.0)
    assert bus.last(VehicleState).waypoint == 1
    under = _command("route", 1, waypoints=((5.0, 0.0, 1.0, 0, 0, 0),))
    d._on_command(bus.keys.command, under)
    assert not bus.last(CommandAck).accepted and "under the ground" in bus.last(CommandAck).reason
    now = time.time()
    route = MissionCommand(SCHEMA_VERSION, 2, "route", now, (), now,
                           waypoints=(5.0, 5.0, -12.0, 0, 0, 0))
    d._on_command(bus.keys.command, route)
    assert bus.last(CommandAck).accepted
    await tick((0.0, 0.0, -10.0), (0.0, 6.0, -10.0))
    assert d.cfg.target == (5.0, 2.0, -12.0)  # the new waypoint plus its slot
    assert (bus.last(VehicleState).route_id, bus.last(VehicleState).waypoint) == (2, 0)
    now = time.time()
    d._on_command(bus.keys.command, MissionCommand(SCHEMA_VERSION, 3, "return", now, (), now))
    assert bus.last(CommandAck).accepted
    await tick((0.0, 0.0, -10.0), (0.0, 6.0, -10.0))  # it is at its start slot: lands
    assert d.cfg.target == (0.0, 0.0, -10.0) and d.phase == "landing"
    await asyncio.sleep(0)
    assert link.calls == ["stop_offboard", "land"]


def test_an_airframe_flight_refuses_a_routed_scenario(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from sim import cli as sim_cli

    path = _scenario(tmp_path)
    code = sim_cli.main(["offline", str(path), "--out", str(tmp_path / "o"), "--airframe",
                         "crisp"])
    assert code == 2 and "does not fly [[routes]]" in capsys.readouterr().err
