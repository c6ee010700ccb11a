"""The geofence from the operator's side (docs/geofence.md): ``[fence]`` in a scenario and a
fleet file, checked naming the key; the offline simulator flies it (a detour that leaves the
fence without it stays inside with it); refusals with the reason and nothing changed: a
waypoint or a ``goto`` outside the fence, a fence that excludes the vehicle's own position
(at start, or a new one); PX4's geofence plan items as a fence."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import msgspec
import numpy as np
import pytest

from companion.avoidance import Fence
from companion.config import ConfigError, load_config
from companion.daemon import Daemon
from companion.geofence import FenceRefused, fence_from_items
from companion.link import FrameMap, LinkError, OwnState
from companion.routes import _north_east
from companion.scenario import ScenarioError, load_scenario
from companion.schema import SCHEMA_VERSION, MissionCommand
from sim.offline import run_offline

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"

SCENARIO = """
[scenario]
name = "fenced_detour"
duration_s = 30.0
dt_s = 0.1
strategy = "independent"

[limits]
v_max = 5.0
max_altitude_m = 12.0

[[vehicles]]
id = 0
start = [0.0, 0.0, -10.0]
target = [60.0, 0.0, -10.0]

[[obstacles]]
id = "pylon"
radius_m = 5.0
start = [30.0, 0.0, -10.0]

[fence]
inclusion_ne_m = [[-10.0, -2.5], [-10.0, 20.0], [70.0, 20.0], [70.0, -2.5]]

[[fence.exclusion_circles]]
centre_ne_m = [30.0, 10.5]
radius_m = 3.0
"""

#: Around the example fleet's vehicles (starts n 0, e 0..30; targets n 100).
FLEET_FENCE = """
[fence]
inclusion_ne_m = [[-20.0, -20.0], [-20.0, 60.0], [120.0, 60.0], [120.0, -20.0]]
[[fence.exclusion]]
vertices_ne_m = [[50.0, 100.0], [60.0, 100.0], [55.0, 110.0]]
"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _fleet(tmp_path: Path, fence: str = FLEET_FENCE) -> Path:
    return _write(tmp_path, "fleet.toml", EXAMPLE.read_text() + fence)


def test_offline_flies_the_fence_a_detour_that_leaves_it_without_stays_inside_with(
        tmp_path: Path) -> None:
    """The pylon on the straight line is passed on the west (e < -2.5) without a fence; with
    the fence's west edge at e = -2.5 the detour goes east, inside by the margin, and
    arrives. The second flight is what makes the first one's check able to fail."""
    s = load_scenario(_write(tmp_path, "s.toml", SCENARIO))
    fence = s.params().fence
    assert fence is not None
    fenced = run_offline(s).track.vehicle_ned_m[:, 0]
    free = run_offline(msgspec.structs.replace(s, fence=type(s.fence)())).track.vehicle_ned_m[:, 0]
    assert fence.clearance_m(free[:, :2]).min() < -1.0  # without the fence it leaves it
    assert fence.clearance_m(fenced[:, :2]).min() >= fence.margin_m - 1e-6
    assert np.linalg.norm(fenced[-1] - (60.0, 0.0, -10.0)) < 2.0


@pytest.mark.parametrize("change, key", [
    ('inclusion_ne_m = [[-10.0, -2.5], [-10.0, 20.0]]', "$.fence.inclusion_ne_m: need 3"),
    ('inclusion_ne_m = [[-10.0, -2.5], [70.0, 20.0], [-10.0, 20.0], [70.0, -2.5]]',
     "$.fence.inclusion_ne_m: edges"),
    ('inclusion_ne_m = [[-10.0, nan], [-10.0, 20.0], [70.0, 20.0]]', "$.fence.inclusion_ne_m"),
    ('inclusion_ne_m = [[10.0, -2.5], [10.0, 20.0], [70.0, 20.0], [70.0, -2.5]]',
     "$.vehicles[0].start: start [0.0, 0.0] (north, east m) is 10.0 m outside the fence"),
])
def test_a_bad_scenario_fence_is_refused_naming_the_key(tmp_path: Path, change: str,
                                                        key: str) -> None:
    body = SCENARIO.replace(
        "inclusion_ne_m = [[-10.0, -2.5], [-10.0, 20.0], [70.0, 20.0], [70.0, -2.5]]", change)
    with pytest.raises(ScenarioError) as caught:
        load_scenario(_write(tmp_path, "s.toml", body))
    assert key in str(caught.value)


def test_a_route_waypoint_outside_the_fence_is_refused(tmp_path: Path) -> None:
    body = SCENARIO + """
[[routes]]
waypoints = [{ ned_m = [30.0, 15.0, -10.0] }, { ned_m = [60.0, 30.0, -10.0] }]
"""
    with pytest.raises(ScenarioError, match=r"waypoint 1: vehicle 0: target \[60.0, 30.0, -10.0\]"
                                            r" is 10.0 m outside the fence"):
        load_scenario(_write(tmp_path, "s.toml", body.replace(
            'target = [60.0, 0.0, -10.0]\n', '')))


def test_the_fleet_file_fence_reaches_every_vehicle_and_its_planner(tmp_path: Path) -> None:
    cfg = load_config(_fleet(tmp_path), 1)
    fence = cfg.fence.to_fence()
    assert fence is not None and len(fence.exclusion) == 1
    assert Daemon(cfg).planner.params.fence == fence
    # no [fence]: no fence at all
    assert Daemon(load_config(EXAMPLE, 1)).planner.params.fence is None


def test_a_fleet_file_whose_fence_excludes_a_start_or_target_is_refused(tmp_path: Path) -> None:
    tight = FLEET_FENCE.replace("[120.0, 60.0], [120.0, -20.0]", "[90.0, 60.0], [90.0, -20.0]")
    with pytest.raises(ConfigError, match=r"target \[100.0, 0.0\] \(north, east m\) is 10.0 m "
                                          r"outside the fence \(.*\) - at `\$.target`"):
        load_config(_fleet(tmp_path, tight), 0)


def _flying(path: Path, at: tuple[float, float, float]) -> Daemon:
    d = Daemon(load_config(path, 0))
    d.link = SimpleNamespace(own=OwnState(time.time(), np.array(at), np.zeros(3)))  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    return d


def test_a_goto_outside_the_fence_is_refused_and_nothing_changes(tmp_path: Path) -> None:
    d = _flying(_fleet(tmp_path), (10.0, 0.0, -10.0))
    now = time.time()
    goto = MissionCommand(SCHEMA_VERSION, 3, "goto", now, (), now + 0.5,
                          offset_ned_m=(100.0, 0.0, 0.0))
    ok, why = d.commands.receive(goto, "flying", True, now)
    assert not ok and "outside the fence" in why
    assert d.commands.pending is None and d.route.route.waypoints[-1].ned_m[0] < 120.0


def test_a_new_fence_that_excludes_the_vehicle_is_refused_and_nothing_changes(
        tmp_path: Path) -> None:
    d = _flying(_fleet(tmp_path), (10.0, 0.0, -10.0))
    before = d.planner
    elsewhere = Fence(inclusion=(((200.0, 0.0), (200.0, 50.0), (300.0, 50.0)),))
    ok, why = d.take_fence(elsewhere, "px4")
    assert not ok and "the vehicle's own position [10.0, 0.0]" in why
    assert d.planner is before and d.route.fence == before.params.fence
    # one that holds the vehicle and its route's targets is flown from now on
    wide = Fence(inclusion=(((-50.0, -50.0), (-50.0, 80.0), (150.0, 80.0), (150.0, -50.0)),))
    assert d.take_fence(wide, "px4") == (True, "accepted")
    assert d.planner.params.fence == wide and d.route.fence == wide
    # one that holds the vehicle but not the route's target (n 100) is refused too
    short = Fence(inclusion=(((-50.0, -50.0), (-50.0, 80.0), (50.0, 80.0), (50.0, -50.0)),))
    ok, why = d.take_fence(short, "px4")
    assert not ok and "outside the fence" in why and d.planner.params.fence == wide


async def test_a_vehicle_outside_the_fleet_files_fence_does_not_take_off(tmp_path: Path) -> None:
    d = _flying(_fleet(tmp_path), (-40.0, 0.0, 0.0))
    with pytest.raises(LinkError, match=r"the fence excludes this vehicle, it does not take "
                                        r"off: the vehicle's own position \[-40.0, 0.0\]"):
        await d._setup_fence()


ORIGIN = (47.397742, 8.545594, 488.0)


def _item(command: int, n: float, e: float, param1: float = 0.0) -> SimpleNamespace:
    # invert the fleet frame's projection near the origin (metres to degrees)
    lat = ORIGIN[0] + n / 6371000.0 * 180.0 / np.pi
    lon = ORIGIN[1] + e / (6371000.0 * np.cos(np.radians(ORIGIN[0]))) * 180.0 / np.pi
    return SimpleNamespace(command=command, param1=param1, x=round(lat * 1e7), y=round(lon * 1e7))


def test_px4_geofence_plan_items_become_a_fence_in_the_fleet_frame() -> None:
    square = [(0.0, 0.0), (0.0, 100.0), (100.0, 100.0), (100.0, 0.0)]
    items = [*(_item(5001, n, e, 4) for n, e in square), _item(5004, 50.0, 50.0, 10.0),
             _item(5000, 10.0, 10.0)]
    fence = fence_from_items(items, ORIGIN, 1.5)
    assert fence is not None and fence.margin_m == 1.5
    np.testing.assert_allclose(fence.inclusion[0], square, atol=0.02)  # 1e-7 deg ~ 1 cm
    assert fence.exclusion_circles[0].radius_m == 10.0
    assert _north_east(ORIGIN, items[0].x / 1e7, items[0].y / 1e7) == pytest.approx((0, 0),
                                                                                    abs=0.02)
    assert fence_from_items([], ORIGIN, 1.0) is None
    with pytest.raises(FenceRefused, match="fence item 0: a polygon of 4"):
        fence_from_items(items[:3], ORIGIN, 1.0)
    with pytest.raises(FenceRefused, match="command 16 is no fence item"):
        fence_from_items([_item(16, 0, 0)], ORIGIN, 1.0)


def test_a_live_run_gives_the_scenarios_fence_to_every_companion(tmp_path: Path) -> None:
    from sim.runner import LiveRun, RunOptions

    s = load_scenario(_write(tmp_path, "s.toml", SCENARIO))
    run = LiveRun(s, tmp_path / "out", RunOptions(insecure=True))
    run.write_files()
    assert load_config(run.fleet_file, 0).fence.to_fence() == s.params().fence
