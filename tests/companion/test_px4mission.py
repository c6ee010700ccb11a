"""The leader's PX4 mission as the formation's route (companion/px4mission.py): the pure
converter (items -> fleet-frame waypoints), every refusal of a whole mission, the leader rule,
the follow-up land or return, the ``[mission] source`` key and its credential, and the watcher
on fakes (what it publishes, tells the ground station, and leaves alone)."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from companion import pki, px4mission
from companion.config import ConfigError, load_config
from companion.px4mission import (
    MAX_ITEMS,
    MissionRoute,
    Px4MissionWatcher,
    RawItem,
    Refused,
    follow_up_due,
    leader_of,
    mission_route,
)
from companion.routes import Route, _north_east, load_route_file
from companion.scenario import WaypointSpec

ORIGIN = (47.397742, 8.545594, 488.0)
HOME_M = 488.0
SLOTS = {0: (0.0, -3.0, 0.0), 1: (0.0, 3.0, 0.0)}
ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "config" / "fleet" / "example.toml"


def item(seq: int, command: int = 16, north_m: float = 0.0, east_m: float = 0.0,
         alt_m: float = 10.0, p1: float = 0.0, p2: float = 0.0, frame: int = 6) -> RawItem:
    """An item at ``north_m``, ``east_m`` of the origin (degE7, as MAVSDK gives it)."""
    lat = ORIGIN[0] + math.degrees(north_m / 6371000.0)
    lon = ORIGIN[1] + math.degrees(east_m / (6371000.0 * math.cos(math.radians(ORIGIN[0]))))
    return RawItem(seq, frame, command, p1, p2, 0.0, math.nan, round(lat * 1e7), round(lon * 1e7),
                   alt_m)


def here(seq: int, command: int) -> RawItem:
    """A land or return with no position (latitude and longitude 0: "here")."""
    return RawItem(seq, 6, command, 0.0, 0.0, 0.0, math.nan, 0, 0, 0.0)


def square(then: int | None = 21) -> list[RawItem]:
    items = [item(0, north_m=10.0), item(1, north_m=10.0, east_m=10.0, p1=2.0, p2=1.5),
             item(2, 19, east_m=10.0, p1=3.0, alt_m=12.0), item(3, north_m=0.5, east_m=0.5)]
    return items + ([here(4, then)] if then is not None else [])


def route(items: list[RawItem], **kw: Any) -> MissionRoute | None:
    return mission_route(items, ORIGIN, HOME_M, SLOTS, kw.pop("floor_m", 2.0),
                         kw.pop("ceiling_m", None))


# ---- the converter -----------------------------------------------------------------------
def test_waypoints_loiter_and_land_become_the_route_in_the_fleet_frame() -> None:
    got = route(square())
    assert got is not None and got.then == "land"
    assert len(got.waypoints) == 4
    # degE7 rounding is at most 0.5e-7 deg: 6 mm of north, 4 mm of east
    for w, (n, e, d) in zip(got.waypoints, [(10, 0, -10), (10, 10, -10), (0, 10, -12),
                                            (0.5, 0.5, -10)]):
        assert w.ned_m == pytest.approx((n, e, d), abs=0.01)
    assert got.waypoints[1].hold_s == 2.0 and got.waypoints[1].acceptance_radius_m == 1.5
    assert got.waypoints[2].hold_s == 3.0 and got.waypoints[2].acceptance_radius_m is None
    assert got.waypoints[0].hold_s == 0.0 and got.waypoints[0].acceptance_radius_m is None


def test_the_projection_is_the_one_routes_and_the_frame_map_use() -> None:
    it = item(0, north_m=123.0, east_m=-45.0)
    got = route([it])
    assert got is not None
    n, e = _north_east(ORIGIN, it.x * 1e-7, it.y * 1e-7)
    assert got.waypoints[0].ned_m[:2] == pytest.approx((n, e), abs=1e-9)


def test_the_same_mission_as_a_qgc_plan_gives_the_same_waypoints(tmp_path: Path) -> None:
    items = square(None)
    plan = {"fileType": "Plan", "mission": {"items": [
        {"type": "SimpleItem", "command": i.command, "frame": 3,
         "params": [i.param1, i.param2, 0, None, i.x * 1e-7, i.y * 1e-7, i.z]} for i in items]}}
    path = tmp_path / "square.plan"
    path.write_text(__import__("json").dumps(plan))
    from_plan = load_route_file(path, ORIGIN)
    got = route(items)
    assert got is not None and got.then == "arrive"
    assert [x for w in got.waypoints for x in w.ned_m] == pytest.approx(
        [x for w in from_plan for x in w.ned_m])
    assert [w.hold_s for w in got.waypoints] == [w.hold_s for w in from_plan]


def test_amsl_altitudes_are_taken_from_the_origin_and_relative_ones_from_home() -> None:
    amsl = mission_route([item(0, alt_m=500.0, frame=5)], ORIGIN, HOME_M, SLOTS)
    assert amsl is not None and amsl.waypoints[0].ned_m[2] == pytest.approx(-12.0)
    hill = mission_route([item(0, alt_m=10.0)], ORIGIN, 491.0, SLOTS)  # home 3 m up a hill
    assert hill is not None and hill.waypoints[0].ned_m[2] == pytest.approx(-13.0)


def test_a_return_at_the_end_is_the_formations_return_and_a_land_with_a_position_a_last_leg(
        ) -> None:
    got = route(square(20))
    assert got is not None and got.then == "return" and len(got.waypoints) == 4
    for ground_m in (0.0, math.nan):  # a land's altitude is not flown to: any, or none
        land_there = route([item(0, north_m=10.0, alt_m=15.0),
                            item(1, 21, north_m=20.0, alt_m=ground_m)])
        assert land_there is not None and land_there.then == "land"
        assert land_there.waypoints[-1].ned_m == pytest.approx((20.0, 0.0, -15.0), abs=0.01)
    alone = route([here(0, 20)])
    assert alone is not None and alone.waypoints == () and alone.then == "return"


def test_an_empty_mission_is_nothing_to_fly_not_a_refusal() -> None:
    assert route([]) is None
    assert route([RawItem(0, 6, 22, 0, 0, 0, 0, 0, 0, 10)]) is None  # a takeoff alone


def test_a_first_takeoff_as_ground_stations_write_it_is_passed_over() -> None:
    plain = route(square(20))
    qgc = route([RawItem(0, 6, 22, 0, 0, 0, 0, 0, 0, 10),
                 *(i._replace(seq=i.seq + 1) for i in square(20))])
    assert plain is not None and qgc == plain


# ---- refusals: the whole mission, with the reason -----------------------------------------
@pytest.mark.parametrize("items, why", [
    ([item(0), RawItem(1, 2, 177, 0, 3, 0, 0, 0, 0, 0)], r"item 1: DO_JUMP is not flown"),
    ([item(0), RawItem(1, 6, 22, 0, 0, 0, 0, 0, 0, 10), item(2)], r"item 1: NAV_TAKEOFF is not "
                                                                  r"flown"),
    ([item(k, north_m=k) for k in range(MAX_ITEMS + 1)], rf"{MAX_ITEMS + 1} items, more than "
                                                          rf"{MAX_ITEMS}"),
    ([item(0, alt_m=math.nan)], r"item 0: position .* not a finite"),
    ([item(0, p1=math.nan)], r"item 0: hold nan s"),
    ([item(0, p1=-1.0)], r"item 0: hold -1.0 s"),
    ([item(0, alt_m=-5.0)], r"waypoint 0: vehicle 0's slot target .* on or under the ground"),
    ([item(0, alt_m=1.0)], r"waypoint 0: vehicle 0: .*below the floor"),
    ([item(0, alt_m=10.0), item(1, alt_m=200.0)], r"waypoint 1: vehicle 0: .*above the ceiling"),
    ([item(0, frame=1)], r"item 0: frame 1 is not global"),
    ([item(0, frame=11)], r"item 0: frame 11 is not global"),
    ([item(0, north_m=30_000.0)], r"item 0: 30.0 km from the fleet origin"),
    ([item(0), here(1, 21), item(2)], r"item 2: after the land at item 1"),
    ([here(0, 20), item(1)], r"item 1: after the return at item 0"),
    ([item(0, 21, north_m=5.0, alt_m=0.0)], r"item 0: a NAV_LAND with a position needs a "
                                            r"waypoint before it"),
])
def test_a_mission_is_refused_as_a_whole_naming_the_item(items: list[RawItem], why: str) -> None:
    with pytest.raises(Refused, match=why):
        route(items, ceiling_m=100.0)


def test_ten_thousand_items_and_a_do_jump_loop_are_refused_before_anything_else() -> None:
    loop = [item(0), item(1, north_m=5.0), RawItem(2, 2, 177, 0, 100, 0, 0, 0, 0, 0)]
    with pytest.raises(Refused, match="DO_JUMP"):
        route(loop)
    with pytest.raises(Refused, match="10000 items"):
        route([item(k % 3) for k in range(10_000)])


def test_relative_altitudes_without_a_home_are_refused() -> None:
    with pytest.raises(Refused, match="no home position"):
        mission_route([item(0)], ORIGIN, None, SLOTS)
    assert mission_route([item(0, alt_m=498.0, frame=5)], ORIGIN, None, SLOTS) is not None


def test_every_refusal_starts_a_short_statustext() -> None:
    """STATUSTEXT carries 50 characters: the item and the verdict come first."""
    with pytest.raises(Refused) as exc:
        route([item(0), RawItem(1, 2, 177, 0, 3, 0, 0, 0, 0, 0)])
    assert f"Mission refused: {exc.value}"[:50].startswith(
        "Mission refused: item 1: DO_JUMP is not flown")


# ---- leader and follow-up ----------------------------------------------------------------
def test_the_leader_is_the_lowest_live_id_and_the_next_one_takes_over() -> None:
    members = [2, 5, 7]
    assert leader_of(members, 5, {2, 5, 7}) == 2
    assert leader_of(members, 7, {2, 5, 7}) == 2
    assert leader_of(members, 5, {5, 7}) == 5  # 2 lost: 5 leads, as 7 computes too
    assert leader_of(members, 7, {5, 7}) == 5
    assert leader_of(members, 7, set()) == 7  # alone: itself
    assert leader_of(members, 5, {1, 5}) == 5  # a live vehicle of another formation: not a member


def _state(route_id: int, status: str) -> SimpleNamespace:
    return SimpleNamespace(route_id=route_id, status=status)


def test_the_land_or_return_is_sent_once_every_live_member_arrived_at_the_missions_end() -> None:
    assert follow_up_due("land", 9, {0: _state(9, "flying"), 1: _state(9, "arrived")}) is False
    assert follow_up_due("land", 9, {0: _state(9, "arrived"), 1: _state(9, "arrived")}) is True
    assert follow_up_due("return", 9, {0: _state(9, "arrived")}) is True
    # replaced by another route (an operator's), or already landing: never
    assert follow_up_due("land", 9, {0: _state(3, "flying"), 1: _state(9, "arrived")}) is False
    assert follow_up_due("land", 9, {0: _state(11, "flying"), 1: _state(9, "arrived")}) is None
    assert follow_up_due("land", 9, {0: _state(9, "landing"), 1: _state(9, "arrived")}) is None
    assert follow_up_due("arrive", 9, {0: _state(9, "arrived")}) is None


# ---- the fleet-file key and its credential -------------------------------------------------
def _fleet(tmp_path: Path, mission: str, operator: str, vehicle1: str = "") -> Path:
    text = EXAMPLE.read_text().replace("wait_for_go = true", f"wait_for_go = true\n{mission}")
    text = text.replace("\n[limits]", f"\n{operator}\n[limits]", 1)
    if vehicle1:
        old = '[vehicles.mission]\non_arrival = "land"'
        assert old in text
        text = text.replace(old, f"{old}\n{vehicle1}")
    path = tmp_path / "fleet.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def credentials(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fleet")
    pki.init_ca(folder / "pki", "example", days=1.0)
    for role in ("mission", "monitor", "vehicle-0", "vehicle-1", "vehicle-2"):
        pki.issue(folder / "pki", role, days=1.0)
    return folder


def test_source_px4_needs_the_mission_roles_credential_in_operator(credentials: Path) -> None:
    mission = 'source = "px4"'
    op = ('[operator]\nzenoh = { tls_certificate = "pki/mission.pem", '
          'tls_private_key = "pki/mission.key" }\n')
    cfg = load_config(_fleet(credentials, mission, op), 1)
    assert cfg.mission.source == "px4"
    assert cfg.operator_zenoh is not None
    assert pki.role_of(Path(cfg.operator_zenoh.tls_certificate)) == "mission"
    assert cfg.operator_zenoh.connect == cfg.zenoh.connect
    # no [operator]: the top level's monitor credential, which cannot command
    with pytest.raises(ConfigError, match=r"only the mission role may put; \[operator\] zenoh "
                                          r"names a 'monitor' certificate"):
        load_config(_fleet(credentials, mission, ""), 0)
    vehicle = op.replace("mission.", "vehicle-0.")
    with pytest.raises(ConfigError, match=r"a 'vehicle-0' certificate"):
        load_config(_fleet(credentials, mission, vehicle), 0)
    # the default source needs nothing of [operator]
    assert load_config(_fleet(credentials, "", ""), 0).operator_zenoh is None


def test_every_member_of_a_formation_has_the_same_source(credentials: Path) -> None:
    path = _fleet(credentials, "", "", vehicle1='source = "px4"')
    with pytest.raises(ConfigError, match=r"differ in \[mission\] source .* at `\$\.mission\."
                                          r"source`"):
        load_config(path, 0)


def test_source_is_documented_in_the_config_reference() -> None:
    from companion.config import CompanionConfig, Mission
    from docs.hooks.config_reference import comments

    assert "px4" in comments(Mission)["source"]
    assert "mission role" in comments(CompanionConfig)["operator_zenoh"]


# ---- the watcher on fakes ------------------------------------------------------------------
class FakeMissionRaw:
    def __init__(self, items: list[RawItem]) -> None:
        self.items, self.changes = items, asyncio.Queue()

    async def download_mission(self) -> list[RawItem]:
        return list(self.items)

    async def subscribe_mission_changed(self):  # type: ignore[no-untyped-def]
        while True:
            yield await self.changes.get()


class FakeDirect:
    def __init__(self) -> None:
        self.texts: list[str] = []

    async def send_message(self, message: Any) -> None:
        import json

        assert message.message_name == "STATUSTEXT"
        self.texts.append(json.loads(message.fields_json)["text"])


def _daemon(own_id: int = 0) -> SimpleNamespace:
    cfg = SimpleNamespace(
        vehicle_id=own_id, members=[0, 1], formation="", fleet=SimpleNamespace(name="f", origin=ORIGIN),
        control=SimpleNamespace(staleness_s=0.0), limits=SimpleNamespace(min_altitude_m=2.0,
                                                                       max_altitude_m=None))
    planned = Route((0, 1), (WaypointSpec((0.0, 0.0, -10.0)),), SLOTS)
    states = {v: SimpleNamespace(t_meas_s=1e12, route_id=0, status="flying") for v in (0, 1)}
    view = SimpleNamespace(vehicles={("f", v): SimpleNamespace(items=[s]) for v, s in
                                     states.items()})

    async def home() -> SimpleNamespace:
        return SimpleNamespace(absolute_altitude_m=HOME_M)

    return SimpleNamespace(cfg=cfg, view=view, _now=lambda: 1e12, states=states,
                           route=SimpleNamespace(route=planned, progress=SimpleNamespace(
                               route=planned)),
                           link=SimpleNamespace(direct=FakeDirect(),
                                                telemetry=SimpleNamespace(home=home)))


async def _watch(daemon: SimpleNamespace, items: list[RawItem], monkeypatch: pytest.MonkeyPatch,
                 accept: bool = True) -> tuple[Px4MissionWatcher, list[tuple[str, list[Any]]]]:
    sent: list[tuple[str, list[Any]]] = []

    def send(commander: Any, action: str, formation: str, rows: list[Any]) -> tuple[Any, list[Any]]:
        sent.append((action, rows))
        ack = SimpleNamespace(accepted=accept)
        answers = [SimpleNamespace(vehicle=v, accepted=accept, ack=ack,
                                   line=lambda v=v: f"vehicle {v}") for v in (0, 1)]
        return SimpleNamespace(seq=42 + len(sent)), answers

    monkeypatch.setattr(px4mission, "_send_and_wait", send)
    monkeypatch.setattr(px4mission, "open_commander", lambda cfg: None)
    monkeypatch.setattr(px4mission, "LOOK_EVERY_S", 0.02)
    watcher = Px4MissionWatcher(daemon)
    watcher._mission = FakeMissionRaw(items)
    watcher.leading = False
    watcher._task = asyncio.create_task(watcher._run())
    await until(lambda: watcher.leading == (daemon.cfg.vehicle_id == 0) and (
        bool(sent) or watcher.refused or not watcher.leading or daemon.route.route.route_id))
    await asyncio.sleep(0.05)
    return watcher, sent


async def until(done: Any, timeout_s: float = 3.0) -> None:
    """Wait until ``done()`` (the watcher runs on threads too: no fixed sleep fits a loaded
    machine); the assertions after it say what did not happen."""
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        await asyncio.sleep(0.01)


async def test_the_leader_publishes_its_mission_as_a_route_and_lands_the_formation_at_its_end(
        monkeypatch: pytest.MonkeyPatch) -> None:
    daemon = _daemon(0)
    watcher, sent = await _watch(daemon, square(), monkeypatch)
    assert watcher.leading and [a for a, _ in sent] == ["route"]
    expected = route(square())
    assert expected is not None and sent[0][1] == expected.rows()
    assert daemon.link.direct.texts == ["Mission: 4 wp, then land"]
    for s in daemon.states.values():  # the members fly it, then arrive at its end
        s.route_id, s.status = 43, "arrived"
    await until(lambda: len(sent) == 2)
    assert [a for a, _ in sent] == ["route", "land"]
    await watcher.close()


async def test_a_refused_mission_is_told_to_the_ground_station_and_nothing_is_published(
        monkeypatch: pytest.MonkeyPatch) -> None:
    daemon = _daemon(0)
    watcher, sent = await _watch(daemon, [item(0), RawItem(1, 2, 177, 0, 3, 0, 0, 0, 0, 0)],
                                 monkeypatch)
    assert sent == [] and watcher.refused == 1
    assert [t[:45] for t in daemon.link.direct.texts] == [
        "Mission refused: item 1: DO_JUMP is not flown"]
    await watcher.close()


async def test_a_member_that_is_not_the_leader_publishes_nothing_and_the_next_one_takes_over(
        monkeypatch: pytest.MonkeyPatch) -> None:
    daemon = _daemon(1)
    watcher, sent = await _watch(daemon, square(), monkeypatch)
    assert not watcher.leading and sent == []
    daemon.states[0].t_meas_s = 0.0  # vehicle 0 goes silent: 1 leads and reads its own PX4
    await until(lambda: bool(sent))
    assert watcher.leading and [a for a, _ in sent] == ["route"]
    await watcher.close()


async def test_the_route_in_force_is_not_published_again_and_an_empty_mission_changes_nothing(
        monkeypatch: pytest.MonkeyPatch) -> None:
    daemon = _daemon(0)
    flown = route(square(None))
    assert flown is not None
    in_force = Route((0, 1), flown.waypoints, SLOTS, route_id=7)
    daemon.route.route = in_force
    watcher, sent = await _watch(daemon, square(None), monkeypatch)
    await until(lambda: watcher.leading)
    await asyncio.sleep(0.2)
    assert sent == []  # a new leader with the same mission: the formation flies on
    watcher._mission.items = []
    await watcher._mission.changes.put(True)
    watcher._changed.set()
    await asyncio.sleep(0.3)
    assert sent == [] and daemon.link.direct.texts == []
    await watcher.close()


async def test_a_mission_the_members_refuse_is_told_and_gets_no_follow_up(
        monkeypatch: pytest.MonkeyPatch) -> None:
    daemon = _daemon(0)
    watcher, sent = await _watch(daemon, square(), monkeypatch, accept=False)
    assert [a for a, _ in sent] == ["route"] and watcher._follow_up is None
    assert daemon.link.direct.texts == ["Mission refused: vehicle 0"]
    await watcher.close()


def test_a_waypoint_outside_the_fence_in_force_refuses_the_mission() -> None:
    from companion.geofence import FenceSpec

    fence = FenceSpec(inclusion_ne_m=[(-20.0, -20.0), (-20.0, 20.0), (20.0, 20.0),
                                      (20.0, -20.0)]).to_fence()
    inside = [item(0, north_m=10.0)]
    assert mission_route(inside, ORIGIN, HOME_M, SLOTS, fence=fence) is not None
    with pytest.raises(Refused, match=r"waypoint 1: vehicle 0.*fence"):
        mission_route([*inside, item(1, north_m=30.0)], ORIGIN, HOME_M, SLOTS, fence=fence)
