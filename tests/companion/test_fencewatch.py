"""A geofence uploaded to PX4 in flight (docs/geofence.md, companion/fencewatch.py): the fence
on the bus (flat, checked), MISSION_CURRENT's fence id, the members' answers to a ``fence``
command (a fence that excludes the vehicle's own position or a target in force is refused
and nothing changes; an accepted one is flown from the effective tick), and the leader's rule
(only the leader publishes; one that excludes a live member is refused, with a STATUSTEXT)."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from companion import fencewatch
from companion.avoidance import Circle, Fence
from companion.commands import verdict
from companion.config import ConfigError, load_config
from companion.daemon import Daemon
from companion.fencewatch import FenceWatcher, fence_id_of
from companion.geofence import FenceRefused, fence_from_flat, fence_summary, fence_to_flat
from companion.keys import Keys
from companion.link import FrameMap, OwnState
from companion.schema import SCHEMA_VERSION, CommandAck, MissionCommand

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"
#: Around the example fleet (starts n 0, e 0 and 10; targets n 100).
FENCE_TOML = """
[fence]
inclusion_ne_m = [[-20.0, -20.0], [-20.0, 60.0], [120.0, 60.0], [120.0, -20.0]]
"""
WIDE = Fence(inclusion=(((-50.0, -50.0), (-50.0, 80.0), (150.0, 80.0), (150.0, -50.0)),),
             exclusion_circles=(Circle((50.0, 40.0), 5.0),), margin_m=1.5)
ELSEWHERE = Fence(inclusion=(((200.0, 0.0), (200.0, 50.0), (300.0, 50.0)),))
#: Holds the vehicles but not the route's targets (n 100).
SHORT = Fence(inclusion=(((-50.0, -50.0), (-50.0, 80.0), (50.0, 80.0), (50.0, -50.0)),))


# ---- the fence on the bus -------------------------------------------------------------------
def test_a_fence_crosses_the_bus_flat_and_comes_back_the_same() -> None:
    polygons = Fence(inclusion=WIDE.inclusion, exclusion=(((1.0, 1.0), (2.0, 1.0), (1.5, 2.0)),),
                     inclusion_circles=(Circle((300.0, 0.0), 40.0),),
                     exclusion_circles=WIDE.exclusion_circles, margin_m=0.7)
    flat = fence_to_flat(polygons)
    assert all(isinstance(x, float) for x in flat)  # one flat array: a recording's JSON schema
    assert fence_from_flat(flat) == polygons
    assert fence_to_flat(None) == () and fence_from_flat(()) is None
    assert fence_summary(polygons) == {"zones": 4, "inclusion_vertices": [4],
                                       "inclusion_circles": 1, "exclusions": 2, "margin_m": 0.7}


@pytest.mark.parametrize(("flat", "match"), [
    ((1.0, 9.0, 1.0, 0.0, 0.0, 1.0), "kind 9"),
    ((1.0, 1.0, 4.0, 0.0, 0.0, 1.0, 0.0), "numbers of 8"),
    ((1.0, 3.0, 2.0, 0.0, 0.0, 1.0, 5.0, 5.0, 1.0), "a circle's count is 1"),
    ((1.0, 1.0, 3.0, 0.0, 0.0, 1.0, 0.0, float("nan"), 1.0), "not finite"),
    ((1.0, 1.0, 4.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0), "invalid fence"),  # a bow tie
    ((1.0, 1.0), "no kind and count"),
])
def test_a_malformed_flat_fence_is_refused_naming_the_problem(flat: tuple[float, ...],
                                                              match: str) -> None:
    with pytest.raises(ValueError, match=match):
        fence_from_flat(flat)


def test_mission_currents_fence_id_is_read_from_mavsdks_fields() -> None:
    fields = {"message_name": "MISSION_CURRENT", "seq": 0, "fence_id": 2763240481, "mission_id": 0}
    assert fence_id_of(json.dumps(fields)) == 2763240481
    assert fence_id_of(json.dumps({"seq": 0})) is None  # a MAVLink 1 or old PX4 message
    assert fence_id_of("not json") is None and fence_id_of('{"fence_id": true}') is None


# ---- a member's answer ----------------------------------------------------------------------
def _flying(tmp_path: Path, at: tuple[float, float, float] = (10.0, 0.0, -10.0)) -> Daemon:
    path = tmp_path / "fleet.toml"
    path.write_text(EXAMPLE.read_text() + FENCE_TOML)
    d = Daemon(load_config(path, 0))
    d.link = SimpleNamespace(own=OwnState(time.time(), np.array(at), np.zeros(3)))  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    d.phase = "flying"
    return d


def _fence_command(seq: int, fence: Fence | None, lead_s: float = 0.0) -> MissionCommand:
    now = time.time()
    return MissionCommand(SCHEMA_VERSION, seq, "fence", now + lead_s, (), now,
                          fence=fence_to_flat(fence))


async def test_an_accepted_fence_command_is_flown_from_its_effective_tick(tmp_path: Path) -> None:
    d = _flying(tmp_path)
    before = d.fence
    now = time.time()
    ok, why = d.commands.receive(_fence_command(7, WIDE, lead_s=0.5), "flying", True, now)
    assert ok, why
    await d._apply_command(now, np.zeros(3), np.zeros(3))  # before the effective time
    assert d.fence == before
    await d._apply_command(now + 1.0, np.zeros(3), np.zeros(3))
    assert d.fence == WIDE and d.planner.params.fence == WIDE and d.route.fence == WIDE


@pytest.mark.parametrize(("fence", "why"), [
    (ELSEWHERE, "the vehicle's own position [10.0, 0.0]"),
    (SHORT, "outside the fence"),
])
def test_a_fence_command_that_excludes_the_vehicle_or_a_target_is_refused_nothing_changes(
        tmp_path: Path, fence: Fence, why: str) -> None:
    d = _flying(tmp_path)
    before, told = d.fence, []
    d.gcs = SimpleNamespace(tell=lambda severity, text: told.append((severity, text)))  # type: ignore[assignment]
    puts: list[tuple[str, Any]] = []
    d.bus = SimpleNamespace(keys=Keys(d.cfg.fleet.name),  # type: ignore[assignment]
                            put=lambda key, payload: puts.append((key, payload)))
    d._on_command(d.bus.keys.command, _fence_command(8, fence))
    (key, ack), = puts
    assert key == d.bus.keys.ack(0) and isinstance(ack, CommandAck)
    assert not ack.accepted and why in ack.reason, ack.reason
    assert d.commands.pending is None and d.fence == before
    assert told and told[0][0] == 4 and told[0][1].startswith("Fence refused: ")


def test_a_fence_command_with_bad_zones_is_refused(tmp_path: Path) -> None:
    d = _flying(tmp_path)
    now = time.time()
    bad = MissionCommand(SCHEMA_VERSION, 9, "fence", now, (), now, fence=(1.0, 9.0, 1.0))
    ok, why = d.commands.receive(bad, "flying", True, now)
    assert not ok and "fence: zone at 1" in why and d.commands.pending is None


def test_a_fence_command_is_taken_in_flight_and_before_the_go_not_during_setup() -> None:
    for phase in ("positioning", "ready", "flying", "arrived", "holding"):
        assert verdict("fence", phase, True)[0], phase  # type: ignore[arg-type]
    for phase in ("starting", "takeoff", "landing", "aborted", "stopped"):
        assert not verdict("fence", phase, True)[0], phase  # type: ignore[arg-type]


def test_from_px4_needs_the_mission_roles_credential_to_publish_a_new_fence(
        tmp_path: Path) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(EXAMPLE.read_text() + FENCE_TOML + "from_px4 = true\n")
    with pytest.raises(ConfigError, match=r"\[fence\] from_px4: the leader publishes its PX4's "
                                          r"new fence as a command, which only the mission role"):
        load_config(path, 0)


# ---- the leader -----------------------------------------------------------------------------
class _Watcher(FenceWatcher):
    """The watcher with PX4's plan, the members heard and the publishing faked."""

    def __init__(self, d: Daemon, plan: Fence | None | Exception,
                 heard: dict[int, tuple[float, float, float]]) -> None:
        super().__init__(d)
        self.plan, self.heard = plan, heard
        self.sent: list[tuple[int, Fence | None]] = []
        self.told: list[tuple[int, str]] = []

    def _live_positions(self) -> dict[int, tuple[float, float, float]]:
        return self.heard

    async def _publish(self, fence_id: int, fence: Fence | None) -> None:
        self.sent.append((fence_id, fence))

    def _tell(self, severity: int, text: str) -> None:
        self.told.append((severity, text))


def _watch(d: Daemon, monkeypatch: pytest.MonkeyPatch, plan: Fence | None | Exception,
           heard: dict[int, tuple[float, float, float]]) -> _Watcher:
    async def download(*_: object) -> Fence | None:
        if isinstance(plan, Exception):
            raise plan
        return plan

    async def first_autopilot(timeout_s: float) -> object:
        return object()

    monkeypatch.setattr(fencewatch, "download_px4_fence", download)
    d.link.sdk = SimpleNamespace(first_autopilot=first_autopilot)  # type: ignore[union-attr]
    return _Watcher(d, plan, heard)


def test_the_leader_publishes_its_pxs_new_fence(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    d = _flying(tmp_path)
    w = _watch(d, monkeypatch, WIDE, {0: (10.0, 0.0, -10.0), 1: (10.0, 10.0, -10.0)})
    asyncio.run(w.changed(41))
    assert w.sent == [(41, WIDE)] and not w.told and d.fence != WIDE  # only the command changes it


def test_a_fence_that_excludes_a_live_member_is_refused_by_the_leader(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = _flying(tmp_path)
    # vehicle 1 is heard at e 70, outside an inclusion that ends at e 60
    narrow = Fence(inclusion=(((-50.0, -50.0), (-50.0, 60.0), (150.0, 60.0), (150.0, -50.0)),))
    w = _watch(d, monkeypatch, narrow, {0: (10.0, 0.0, -10.0), 1: (10.0, 70.0, -10.0)})
    asyncio.run(w.changed(42))
    assert not w.sent and w.refused == 1
    (severity, text), = w.told
    assert (severity, text) == (4, "Fence refused: vehicle 1 would be 10.0 m out")


def test_no_fence_plan_is_refused_with_its_reason(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    d = _flying(tmp_path)
    w = _watch(d, monkeypatch, FenceRefused("fence item 0: a polygon of 2 vertices"),
               {0: (10.0, 0.0, -10.0)})
    asyncio.run(w.changed(43))
    assert not w.sent and w.told == [(4, "Fence refused: fence item 0: a polygon of 2 vertices")]


def test_a_member_that_does_not_lead_tells_its_ground_station_who_does(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(EXAMPLE.read_text() + FENCE_TOML)
    d = Daemon(load_config(path, 1))
    d.link = SimpleNamespace(own=OwnState(time.time(), np.array((10.0, 10.0, -10.0)), np.zeros(3)))  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    w = _watch(d, monkeypatch, WIDE, {0: (10.0, 0.0, -10.0), 1: (10.0, 10.0, -10.0)})
    asyncio.run(w.changed(44))
    assert not w.sent and w.told == [(4, "Fence not taken: upload to vehicle 0")]


def test_a_cleared_plan_means_the_fleet_files_fence_and_the_fence_in_force_is_not_resent(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = _flying(tmp_path)
    w = _watch(d, monkeypatch, None, {0: (10.0, 0.0, -10.0)})
    asyncio.run(w.changed(0))  # cleared: the fleet file's [fence], which is in force
    assert not w.sent and not w.told
    d.take_fence(WIDE, "test")
    asyncio.run(w.changed(0))  # cleared while another is in force: the fleet file's again
    assert w.sent == [(0, d.cfg.fence.to_fence())]


def test_a_failed_download_is_tried_again_and_changes_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mavsdk.plugins.mission_raw import MissionRawError
    from mavsdk.plugins.mission_raw.mission_raw import MissionRawResult

    d = _flying(tmp_path)
    before = d.fence
    w = _watch(d, monkeypatch, MissionRawError(MissionRawResult.TIMEOUT, "download_geofence()"),
               {0: (10.0, 0.0, -10.0)})
    monkeypatch.setattr(fencewatch, "RETRY_S", 0.0)
    w._handled = 45
    asyncio.run(w.changed(45))
    assert w._handled is None  # the loop looks at fence id 45 again
    assert not w.sent and not w.told and d.fence == before


# ---- companion mission fence FILE -------------------------------------------------------------
def test_a_fence_file_gives_the_zones_and_a_bad_one_is_refused_naming_the_key(
        tmp_path: Path) -> None:
    from companion.geofence import load_fence_file

    good = tmp_path / "fence.toml"
    good.write_text(FENCE_TOML + "margin_m = 2.0\n[[fence.exclusion_circles]]\n"
                                 "centre_ne_m = [50.0, 40.0]\nradius_m = 5.0\n")
    fence = load_fence_file(good)
    assert fence is not None and fence.margin_m == 2.0 and len(fence.exclusion_circles) == 1
    empty = tmp_path / "none.toml"
    empty.write_text("[fence]\n")
    assert load_fence_file(empty) is None  # an empty table: no fence
    bow_tie = tmp_path / "bow.toml"
    bow_tie.write_text("[fence]\ninclusion_ne_m = [[0.0, 0.0], [10.0, 10.0], [0.0, 10.0], "
                       "[10.0, 0.0]]\n")
    with pytest.raises(FenceRefused, match=r"\$\.fence\.inclusion_ne_m: .*cross"):
        load_fence_file(bow_tie)
    px4 = tmp_path / "px4.toml"
    px4.write_text("[fence]\nfrom_px4 = true\n")
    with pytest.raises(FenceRefused, match=r"from_px4 is a fleet file's key"):
        load_fence_file(px4)


def test_companion_mission_fence_refuses_a_bad_file_before_sending(tmp_path: Path) -> None:
    from argparse import Namespace

    from companion.mission_cli import main_from_args

    bad = tmp_path / "fence.toml"
    bad.write_text("[fence]\ninclusion_ne_m = [[0.0, 0.0], [1.0, 1.0]]\n")  # 2 vertices
    args = Namespace(action="fence", point=[str(bad)], config=str(EXAMPLE), credentials=None,
                     connect=None, formation=[], lead_s=0.5, timeout_s=1.0)
    with pytest.raises(ConfigError, match=r"fence\.toml: \$\.fence\.inclusion_ne_m"):
        main_from_args(args)
