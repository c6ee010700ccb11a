"""The MAVLink mission protocol, the same tests on the emulator and on real PX4 SITL.

Three independent clients: pymavlink as a ground station speaking the raw protocol (retries,
bad sequence, capacity, refusal codes, timeout), MAVSDK 4's ``mission_raw`` plugin
(upload, download, clear, set current, geofence, a QGroundControl .plan import), and MAVProxy,
a real ground station on the vehicle's GCS link (``wp load`` of a QGC WPL file, ``wp list``). The expected
values are what PX4 SITL v1.17.0-alpha1 answered (measured; see sim/emulator/README.md).

Backends: the suite's ``vehicle`` fixture (conftest.py), one vehicle per module and backend
on its onboard (API) link, as the companion uses it, and MAVProxy on its GCS link; the tests
run in file order.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import queue
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sim.emulator.mission import mission_crc32  # noqa: E402

from .backends import Vehicle, mavsdk_configuration  # noqa: E402

pytestmark = pytest.mark.timeout(120)
VEHICLE_GCS_LINK = True  # MAVProxy's link (conftest.py)

G = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
LAT0, LON0 = 473977420, 85455940  # PX4 SITL's home, 1e-7 deg
NAN = math.nan

# (frame, command, param1..4, x, y, z) as sent ...
MISSION = [
    (G, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, LAT0, LON0, 10),
    (G, M.MAV_CMD_NAV_WAYPOINT, 1.5, 2.0, 3.0, -90, LAT0 + 1000, LON0, 12),
    (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, 5, -1, 0, 0, 0, 0),
    (G, M.MAV_CMD_NAV_LOITER_TIME, 4, 1, 7, 45, LAT0 + 1000, LON0 + 1000, 12),
    (M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0),
    (G, M.MAV_CMD_NAV_LAND, 0, 2, 0, 30, LAT0, LON0, 0),
]
# ... and as PX4 gives them back (dataman keeps only what the command uses: a waypoint's param3
# is dropped, its yaw wrapped to 0-360; a loiter's force-heading and exit flags become 0/1).
MISSION_DOWNLOADED = [
    (G, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, LAT0, LON0, 10),
    (G, M.MAV_CMD_NAV_WAYPOINT, 1.5, 2.0, 0, 270, LAT0 + 1000, LON0, 12),
    (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, 5, -1, 0, 0, 0, 0),
    (G, M.MAV_CMD_NAV_LOITER_TIME, 4, 1, 7, 1, LAT0 + 1000, LON0 + 1000, 12),
    (M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0),
    (G, M.MAV_CMD_NAV_LAND, 0, 2, 0, 30, LAT0, LON0, 0),
]
POLY = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
FENCE = [(G, POLY, 4, 0, 0, 0, LAT0 - 2000, LON0 - 2000, 0), (G, POLY, 4, 0, 0, 0, LAT0 + 2000, LON0 - 2000, 0),
         (G, POLY, 4, 0, 0, 0, LAT0 + 2000, LON0 + 2000, 0), (G, POLY, 4, 0, 0, 0, LAT0 - 2000, LON0 + 2000, 0),
         (G, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 15, 0, 0, 0, LAT0 + 500, LON0 + 500, 0)]
MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED = 1, 2
REQUESTS = {"MISSION_REQUEST_INT", "MISSION_REQUEST"}


# ---- a pymavlink ground station -------------------------------------------------------------
class Gcs:
    def __init__(self, vehicle: Vehicle) -> None:
        self.target = vehicle.sysid
        self.conn = mavutil.mavlink_connection(vehicle.pymavlink_url, source_system=245, source_component=190,
                                               dialect="common")
        self.mav: M.MAVLink = self.conn.mav

    def recv(self, types: str | set[str], timeout_s: float = 3.0,
             cond: Callable[[Any], bool] | None = None) -> Any:
        wanted = {types} if isinstance(types, str) else types
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is not None and m.get_srcSystem() == self.target and m.get_type() in wanted and (
                    cond is None or cond(m)):
                return m
        return None

    def drain(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.conn.recv_match(blocking=True, timeout=0.05)

    def flush(self) -> None:
        """Throw away what queued up unread. The onboard link streams some 300 messages a
        second: left unread for a few seconds the socket's buffer is full, the kernel drops
        what comes next, and the answer to the next request is lost with it."""
        sock = self.conn.port  # non-blocking (pymavlink's udp)
        with contextlib.suppress(BlockingIOError):
            while True:
                sock.recv(65536)

    def item(self, seq: int, it: tuple, mission_type: int = 0, current: int = 0) -> None:
        frame, cmd, p1, p2, p3, p4, x, y, z = it
        self.mav.mission_item_int_send(self.target, 1, seq, frame, cmd, current, 1, p1, p2, p3, p4, x, y, z,
                                       mission_type)

    def upload(self, items: list[tuple], mission_type: int = 0) -> Any:
        """The whole upload; the MISSION_ACK that ends it (None if none came)."""
        self.mav.mission_count_send(self.target, 1, len(items), mission_type)
        while True:
            r = self.recv(REQUESTS | {"MISSION_ACK"}, 3.0)
            if r is None or r.get_type() == "MISSION_ACK":
                return r
            self.item(r.seq, items[r.seq], mission_type)

    def count(self, mission_type: int = 0) -> Any:
        self.mav.mission_request_list_send(self.target, 1, mission_type)
        return self.recv("MISSION_COUNT", cond=lambda m: m.mission_type == mission_type)

    def download(self, mission_type: int = 0) -> list[Any]:
        count = self.count(mission_type)
        assert count is not None, "no MISSION_COUNT"
        items = []
        for seq in range(count.count):
            self.mav.mission_request_int_send(self.target, 1, seq, mission_type)
            items.append(self.recv("MISSION_ITEM_INT", cond=lambda m: m.seq == seq))
            assert items[-1] is not None, f"no MISSION_ITEM_INT {seq}"
        self.mav.mission_ack_send(self.target, 1, M.MAV_MISSION_ACCEPTED, mission_type)
        return items

    def cancel(self, mission_type: int = 0) -> None:
        self.mav.mission_ack_send(self.target, 1, M.MAV_MISSION_OPERATION_CANCELLED, mission_type)
        self.drain(0.3)


@pytest.fixture
def gcs(vehicle: Vehicle) -> Iterator[Gcs]:
    g = Gcs(vehicle)
    assert g.recv("HEARTBEAT", 10.0) is not None, f"no HEARTBEAT from {vehicle}"
    g.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    yield g
    # The module's tests share one vehicle: a transfer a test left open (one lost message on a
    # loaded machine) must not meet the next test. Cancel it, and wait until the vehicle has
    # asked for nothing for 1 s (PX4 gives up on a transfer after 5 s).
    for mission_type in (0, 1, 2):
        g.mav.mission_ack_send(g.target, 1, M.MAV_MISSION_OPERATION_CANCELLED, mission_type)
    deadline = time.monotonic() + 6.0
    while time.monotonic() < deadline and g.recv(REQUESTS, 1.0) is not None:
        pass
    g.conn.close()


def _payload(m: Any) -> bytes:
    """The message's payload as sent (MAVLink 2, unsigned): extension fields pymavlink 2.4 drops."""
    return bytes(m.get_msgbuf()[10:-2])


def opaque_id(m: Any) -> int:
    """MISSION_ACK's or MISSION_COUNT's opaque_id (the plan's CRC-32), 0 when trimmed away."""
    offset = 4 if m.get_type() == "MISSION_ACK" else 5
    return struct.unpack_from("<I", _payload(m).ljust(offset + 4, b"\0"), offset)[0]


def current_ids(m: Any) -> tuple[int, int, int]:
    """MISSION_CURRENT's mission_id, fence_id, rally_points_id."""
    return struct.unpack_from("<III", _payload(m).ljust(18, b"\0"), 6)


def crc(items: list[tuple]) -> int:
    return mission_crc32((f, c, 1, (p1, p2, p3, p4), x, y, z) for f, c, p1, p2, p3, p4, x, y, z in items)


def as_tuple(m: Any) -> tuple:
    return (m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)


def same(a: tuple, b: tuple) -> bool:
    return all((x != x and y != y) or x == pytest.approx(y, abs=1e-5) for x, y in zip(a, b, strict=True))


# ---- pymavlink: the raw protocol -------------------------------------------------------------
def test_empty_vehicle_has_no_plans_and_says_so(gcs: Gcs) -> None:
    for mission_type in (0, 1, 2):
        count = gcs.count(mission_type)
        assert count is not None and count.count == 0
        gcs.mav.mission_ack_send(gcs.target, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    cur = gcs.recv("MISSION_CURRENT", 2.5)
    assert cur is not None and (cur.seq, cur.total) == (0, 65535)
    assert cur.mission_state == MISSION_STATE_NO_MISSION
    assert current_ids(cur) == (0, 0, 0)


def test_upload_is_acked_with_the_plans_crc_and_downloads_as_px4_keeps_it(gcs: Gcs) -> None:
    ack = gcs.upload(MISSION)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == 0
    assert opaque_id(ack) == crc(MISSION)
    count = gcs.count()
    assert count.count == len(MISSION) and opaque_id(count) == crc(MISSION)
    gcs.mav.mission_ack_send(gcs.target, 1, M.MAV_MISSION_ACCEPTED, 0)
    # PX4 flags no item current until its navigator has taken the new mission (measured: a
    # download at once had none, one after the next MISSION_CURRENT had item 0): wait for it.
    # Under load PX4 also sent one with the new total still at NO_MISSION (1) first.
    cur = gcs.recv("MISSION_CURRENT", 2.5,
                   cond=lambda m: m.total == len(MISSION) and m.mission_state != MISSION_STATE_NO_MISSION)
    assert cur is not None and (cur.seq, cur.mission_state) == (0, MISSION_STATE_NOT_STARTED)
    assert current_ids(cur)[0] == crc(MISSION)
    items = gcs.download()
    for got, want in zip(items, MISSION_DOWNLOADED, strict=True):
        assert same(as_tuple(got), want), (got, want)
    assert [m.current for m in items] == [1, 0, 0, 0, 0, 0]
    assert [m.autocontinue for m in items] == [1] * len(items)


def test_set_current_moves_mission_current_and_ignores_an_index_outside(gcs: Gcs) -> None:
    gcs.mav.mission_set_current_send(gcs.target, 1, 3)
    assert gcs.recv("MISSION_CURRENT", 1.5, cond=lambda m: m.seq == 3) is not None
    gcs.mav.mission_set_current_send(gcs.target, 1, 99)
    gcs.drain(0.3)
    cur = gcs.recv("MISSION_CURRENT", 1.5)
    assert cur.seq == 3
    assert [m.current for m in gcs.download()] == [0, 0, 0, 1, 0, 0]


def test_requests_repeat_every_quarter_second_and_an_item_out_of_sequence_is_ignored(gcs: Gcs) -> None:
    gcs.mav.mission_count_send(gcs.target, 1, 2, 0)
    t0 = time.monotonic()
    times = []
    while time.monotonic() - t0 < 1.2:
        r = gcs.recv(REQUESTS, 1.2 - (time.monotonic() - t0))
        if r is not None:
            assert r.seq == 0
            times.append(time.monotonic())
    gaps = [b - a for a, b in zip(times, times[1:])]
    # PX4 SITL: 0.22-0.30 s between repeats (9 in 2.2 s), here with another instance's load.
    assert len(times) >= 4 and all(0.15 < g < 0.45 for g in gaps), gaps
    gcs.item(1, MISSION[1])  # seq 1 while 0 is expected: no answer, 0 is asked for again
    r = gcs.recv(REQUESTS | {"MISSION_ACK"}, 1.0)
    assert r is not None and r.get_type() != "MISSION_ACK" and r.seq == 0
    gcs.cancel()
    assert gcs.count().count == len(MISSION)  # the stored mission is untouched
    gcs.mav.mission_ack_send(gcs.target, 1, M.MAV_MISSION_ACCEPTED, 0)


@pytest.mark.parametrize("item, result", [
    ((M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 10, 10, -5), M.MAV_MISSION_UNSUPPORTED_FRAME),
    ((G, 999, 0, 0, 0, 0, LAT0, LON0, 5), M.MAV_MISSION_UNSUPPORTED),
    ((G, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, LAT0, LON0, 5), M.MAV_MISSION_UNSUPPORTED),  # needs frame 2
    ((G, POLY, 4, 0, 0, 0, LAT0, LON0, 5), M.MAV_MISSION_ERROR),  # a fence vertex in a mission
], ids=["local-frame", "unknown-command", "rtl-in-global-frame", "fence-item"])
def test_a_bad_item_ends_the_upload_with_px4s_code_and_keeps_the_old_mission(
        gcs: Gcs, item: tuple, result: int) -> None:
    ack = gcs.upload([MISSION[0], item])
    assert ack is not None and ack.type == result
    count = gcs.count()
    assert count.count == len(MISSION) and opaque_id(count) == crc(MISSION)
    gcs.mav.mission_ack_send(gcs.target, 1, M.MAV_MISSION_ACCEPTED, 0)


def test_an_item_of_another_plan_type_is_an_error(gcs: Gcs) -> None:
    gcs.mav.mission_count_send(gcs.target, 1, 1, 0)
    assert gcs.recv(REQUESTS) is not None
    gcs.item(0, MISSION[0], mission_type=1)
    ack = gcs.recv("MISSION_ACK")
    assert ack is not None and ack.type == M.MAV_MISSION_ERROR
    gcs.cancel()


@pytest.mark.parametrize("mission_type, capacity", [(0, 10000), (1, 64), (2, 32)], ids=["mission", "fence", "rally"])
def test_capacity_one_more_item_is_no_space(gcs: Gcs, mission_type: int, capacity: int) -> None:
    """PX4 takes a mission of 10,000 items (it asks for item 0) and refuses 10,001: a client
    that must refuse 10,000 has to do it itself."""
    gcs.mav.mission_count_send(gcs.target, 1, capacity + 1, mission_type)
    ack = gcs.recv("MISSION_ACK")
    assert ack is not None and ack.type == M.MAV_MISSION_NO_SPACE and ack.mission_type == mission_type
    gcs.mav.mission_count_send(gcs.target, 1, capacity, mission_type)
    r = gcs.recv(REQUESTS | {"MISSION_ACK"})
    assert r is not None and r.get_type() != "MISSION_ACK" and r.seq == 0
    gcs.cancel(mission_type)


def test_a_download_asking_out_of_order_is_an_error(gcs: Gcs) -> None:
    assert gcs.count().count == len(MISSION)
    gcs.mav.mission_request_int_send(gcs.target, 1, 3, 0)
    ack = gcs.recv({"MISSION_ACK", "MISSION_ITEM_INT"})
    assert ack is not None and ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_ERROR


def test_fence_and_rally_are_stored_as_px4_keeps_them(gcs: Gcs) -> None:
    ack = gcs.upload(FENCE, mission_type=1)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED and opaque_id(ack) == crc(FENCE)
    items = gcs.download(1)
    # PX4 keeps a fence point's position, vertex count or radius: absolute frame, no autocontinue.
    for got, want in zip(items, FENCE, strict=True):
        assert as_tuple(got) == (M.MAV_FRAME_GLOBAL_INT, *want[1:]) and got.autocontinue == 0
    two = [(G, POLY, 2, 0, 0, 0, LAT0, LON0, 0), (G, POLY, 2, 0, 0, 0, LAT0 + 10, LON0, 0)]
    assert gcs.upload(two, mission_type=1).type == M.MAV_MISSION_ERROR  # too few vertices
    rally = [(G, M.MAV_CMD_NAV_RALLY_POINT, 0, 0, 0, 0, LAT0 + 100, LON0, 20)]
    assert gcs.upload(rally, mission_type=2).type == M.MAV_MISSION_ACCEPTED
    assert [as_tuple(m) for m in gcs.download(2)] == rally
    cur = gcs.recv("MISSION_CURRENT", 2.5)
    assert current_ids(cur) == (crc(MISSION), crc(FENCE), crc(rally))


def test_a_download_left_open_keeps_the_link_busy(gcs: Gcs) -> None:
    """No MISSION_ACK after a download: PX4 stays in its send state, and ignores a clear."""
    assert gcs.count(1).count == len(FENCE)
    gcs.mav.mission_clear_all_send(gcs.target, 1, 1)
    assert gcs.recv("MISSION_ACK", 1.0) is None
    gcs.mav.mission_ack_send(gcs.target, 1, M.MAV_MISSION_ACCEPTED, 1)
    gcs.drain(0.2)


def test_clear_one_type_then_all(gcs: Gcs) -> None:
    gcs.mav.mission_clear_all_send(gcs.target, 1, 1)
    ack = gcs.recv("MISSION_ACK")
    assert ack is not None and (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, 1)
    counts = []
    for t in (0, 1, 2):
        counts.append(gcs.count(t).count)
        gcs.mav.mission_ack_send(gcs.target, 1, M.MAV_MISSION_ACCEPTED, t)
    assert counts == [len(MISSION), 0, 1]
    gcs.mav.mission_clear_all_send(gcs.target, 1, M.MAV_MISSION_TYPE_ALL)
    ack = gcs.recv("MISSION_ACK")
    assert ack is not None and (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_ALL)
    for t in (0, 1, 2):
        assert gcs.count(t).count == 0
        gcs.mav.mission_ack_send(gcs.target, 1, M.MAV_MISSION_ACCEPTED, t)
    cur = gcs.recv("MISSION_CURRENT", 2.5)
    assert cur.total == 65535 and cur.mission_state == MISSION_STATE_NO_MISSION


def test_an_abandoned_upload_times_out_after_five_seconds(gcs: Gcs) -> None:
    gcs.mav.mission_count_send(gcs.target, 1, 3, 0)
    t0 = time.monotonic()
    last = t0
    while gcs.recv(REQUESTS, 1.5) is not None:
        last = time.monotonic()
    assert 4.5 < last - t0 < 6.0, last - t0  # PX4 SITL: requests for 5.0 s, then silence
    count = gcs.count()
    assert count is not None and count.count == 0  # idle again: a download is answered
    gcs.mav.mission_ack_send(gcs.target, 1, M.MAV_MISSION_ACCEPTED, 0)


# ---- MAVSDK mission_raw ------------------------------------------------------------------------
QGC_PLAN = {
    "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
    "mission": {
        "version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 5, "hoverSpeed": 5,
        "plannedHomePosition": [47.397742, 8.545594, 488],
        "items": [
            {"type": "SimpleItem", "autoContinue": True, "command": 22, "doJumpId": 1, "frame": 3,
             "params": [0, 0, 0, None, 47.397742, 8.545594, 10]},
            {"type": "SimpleItem", "autoContinue": True, "command": 16, "doJumpId": 2, "frame": 3,
             "params": [0, 0, 0, None, 47.3978, 8.5457, 10]},
            {"type": "SimpleItem", "autoContinue": True, "command": 16, "doJumpId": 3, "frame": 3,
             "params": [2, 0, 0, None, 47.3979, 8.5456, 12]},
            {"type": "SimpleItem", "autoContinue": True, "command": 20, "doJumpId": 4, "frame": 2,
             "params": [0, 0, 0, 0, 0, 0, 0]},
        ],
    },
    "geoFence": {"version": 2, "circles": [], "polygons": [
        {"version": 1, "inclusion": True, "polygon": [[47.3970, 8.5450], [47.3985, 8.5450],
                                                      [47.3985, 8.5465], [47.3970, 8.5465]]}]},
    "rallyPoints": {"version": 2, "points": []},
}


async def _mavsdk(vehicle: Vehicle) -> Any:
    from mavsdk.asyncio import Mavsdk

    sdk = Mavsdk(mavsdk_configuration())
    await sdk.__aenter__()
    await sdk.add_any_connection(vehicle.mavsdk_url)
    drone = await sdk.first_autopilot(timeout_s=10.0)
    assert drone is not None, f"MAVSDK found no autopilot at {vehicle.mavsdk_url}"
    return sdk, drone


def _sdk_item(seq: int, it: tuple, mission_type: int = 0) -> Any:
    from mavsdk.asyncio.plugins.mission_raw import MissionItem

    frame, cmd, p1, p2, p3, p4, x, y, z = it
    return MissionItem(seq, frame, cmd, 1 if seq == 0 else 0, 1, p1, p2, p3, p4, x, y, z, mission_type)


async def test_mavsdk_mission_raw_uploads_downloads_sets_current_and_clears(vehicle: Vehicle,
                                                                           tmp_path: Path) -> None:
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync, MissionRawError

    sdk, drone = await _mavsdk(vehicle)
    try:
        mission = MissionRawAsync(drone)
        t0 = time.monotonic()
        await mission.upload_mission([_sdk_item(i, it) for i, it in enumerate(MISSION)])
        got = list(await mission.download_mission())
        elapsed_s = time.monotonic() - t0
        assert len(got) == len(MISSION)
        for g, want in zip(got, MISSION_DOWNLOADED, strict=True):
            assert same((g.frame, g.command, g.param1, g.param2, g.param3, g.param4, g.x, g.y, g.z), want)
        assert elapsed_s < 3.0, elapsed_s  # answered at once, no retries needed

        await mission.set_current_mission_item(2)
        async for progress in mission.subscribe_mission_progress():
            if progress.current == 2:
                assert progress.total == len(MISSION)
                break
        with pytest.raises(MissionRawError):
            await mission.set_current_mission_item(len(MISSION) + 5)

        await mission.upload_geofence([_sdk_item(i, it, 1) for i, it in enumerate(FENCE)])
        fence = list(await mission.download_geofence())
        assert [(f.command, f.x, f.y, f.param1) for f in fence] == [(it[1], it[6], it[7], it[2]) for it in FENCE]

        plan = tmp_path / "route.plan"
        plan.write_text(json.dumps(QGC_PLAN))
        imported = await mission.import_qgroundcontrol_mission(str(plan))
        assert len(imported.mission_items) == 4 and len(imported.geofence_items) == 4
        await mission.upload_mission(list(imported.mission_items))
        back = list(await mission.download_mission())
        assert [i.command for i in back] == [22, 16, 16, 20]
        assert back[2].x == round(47.3979e7) and back[2].param1 == 2

        await mission.clear_mission()
        assert list(await mission.download_mission()) == []
        assert len(list(await mission.download_geofence())) == len(FENCE)  # the fence stays
    finally:
        await sdk.__aexit__(None, None, None)
        await asyncio.sleep(0.1)


# ---- MAVProxy on the GCS link ----------------------------------------------------------------
# A QGC WPL 110 file as MAVProxy's `wp load` takes it: seq, current, frame, command, param1-4,
# lat, lon, alt, autocontinue. MAVProxy sends every row, the first too (ArduPilot's home row),
# so PX4 stores it as item 0: here a takeoff.
WPL_ROWS = [
    (3, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 47.397742, 8.545594, 10),
    (3, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 47.398100, 8.545594, 10),
    (3, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 47.398100, 8.546100, 12),
    (3, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 47.397742, 8.546100, 12),
    (3, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 47.397900, 8.545800, 11),
    (3, M.MAV_CMD_NAV_LOITER_TIME, 5, 0, 0, 0, 47.397900, 8.545800, 11),
    (2, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0),
]
MAVPROXY_BUDGET_S = 20.0


def _write_wpl(path: Path) -> None:
    rows = [f"{i}\t{int(i == 0)}\t{f}\t{c}\t{p1}\t{p2}\t{p3}\t{p4}\t{lat:.7f}\t{lon:.7f}\t{alt}\t1"
            for i, (f, c, p1, p2, p3, p4, lat, lon, alt) in enumerate(WPL_ROWS)]
    path.write_text("QGC WPL 110\n" + "\n".join(rows) + "\n")


class MavProxy:
    """MAVProxy (mavproxy.py) as a child in a process group of its own, driven through its
    stdin as a user types; every output line is kept, so a failure shows what MAVProxy said.

    Only the link and wp modules: the default set also fetches PX4's ~900 parameters, asks for
    FTP and streams, which on a loaded 2-core machine stretched an upload to 9 s. HOME and the
    working directory are the test's, so no ~/.mavinit.scr or aircraft state is read or left."""

    def __init__(self, master: str, target_sysid: int, workdir: Path) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "HOME": str(workdir), "MAVLINK20": "1"}
        env.pop("DISPLAY", None)
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master={master}", "--no-state",
             f"--target-system={target_sysid}", "--default-modules=wp", "--streamrate=-1"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=workdir, env=env, start_new_session=True)
        self.lines: list[str] = []
        self._new: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = f"{time.monotonic() - self.t0:6.2f} {line.rstrip()}"
            self.lines.append(line)
            self._new.put(line)

    def output(self) -> str:
        return "MAVProxy said:\n" + "\n".join(self.lines)

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.lines.append(f"{time.monotonic() - self.t0:6.2f} >>> {command}")
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_for(self, text: str, timeout_s: float) -> list[str]:
        """Every line up to the first one holding text; AssertionError with MAVProxy's output
        when none comes within timeout_s or MAVProxy exits."""
        seen = []
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self._new.get(timeout=min(left, 0.2))
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            seen.append(line)
            if text in line:
                return seen
        raise AssertionError(f"no {text!r} from MAVProxy within {timeout_s} s "
                             f"(exit code {self.proc.poll()}). {self.output()}")

    def close(self) -> None:
        """SIGTERM to the group, stdin closed (its input thread waits on it), SIGKILL if it
        has not gone in 5 s."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5.0)


def _wp_list_row(line: str) -> tuple | None:
    """(command, frame, lat_deg, lon_deg, alt_m, param1) from a `wp list` line such as
    '16 6 47.3981000000 8.5455940000 10.000000 p1=0.0 p2=0.0 p3=0.0 p4=0.0 cur=0 auto=1'."""
    words = line.split()
    for i in range(len(words) - 6):
        if words[i + 5].startswith("p1="):
            try:
                return (int(words[i]), int(words[i + 1]), float(words[i + 2]), float(words[i + 3]),
                        float(words[i + 4]), float(words[i + 5][3:]))
            except ValueError:
                return None
    return None


def test_mavproxy_wp_load_is_stored_as_sent_and_listed_back(vehicle: Vehicle, gcs: Gcs,
                                                             tmp_path: Path) -> None:
    """MAVProxy's `wp load` of a QGC WPL 110 file over the GCS link; the vehicle keeps exactly
    those items (read back over the onboard link with pymavlink and by MAVProxy's `wp list`),
    and a `wp clear` while MAVProxy's unacknowledged `wp list` holds the link is refused as PX4
    refuses it."""
    assert vehicle.gcs_master is not None, "the vehicle fixture opened no GCS link"
    wpl = tmp_path / "route.txt"
    _write_wpl(wpl)
    t0 = time.monotonic()
    mp = MavProxy(vehicle.gcs_master, vehicle.sysid, tmp_path)
    try:
        mp.wait_for(f"Detected vehicle {vehicle.sysid}:", 12.0)
        mp.send(f"wp load {wpl}")
        mp.wait_for(f"Sent all {len(WPL_ROWS)} waypoints", 8.0)
        mp.wait_for("Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 3.0)

        gcs.flush()  # unread while MAVProxy started
        stored = gcs.download()
        assert len(stored) == len(WPL_ROWS), mp.output()
        for got, (frame, cmd, p1, _p2, _p3, _p4, lat, lon, alt) in zip(stored, WPL_ROWS, strict=True):
            # MAVProxy sends MISSION_ITEM_INT with the file's frame (3, relative altitude) and
            # int(deg * 1e7), truncated: 1e-7 deg either way. PX4 answers in the _INT frame.
            assert got.command == cmd and got.param1 == p1, (got, mp.output())
            assert got.frame == {3: G, 2: M.MAV_FRAME_MISSION}[frame], (got, mp.output())
            assert abs(got.x - lat * 1e7) <= 1 and abs(got.y - lon * 1e7) <= 1, (got, mp.output())
            assert got.z == pytest.approx(alt), (got, mp.output())

        mp.send("wp list")
        seen = mp.wait_for(f"Requesting {len(WPL_ROWS)} waypoints", 5.0)
        while sum(_wp_list_row(line) is not None for line in seen) < len(WPL_ROWS):
            seen += mp.wait_for(" p1=", 5.0)
        listed = [row for row in map(_wp_list_row, seen) if row is not None]
        assert [(c, lat, lon, alt, p1) for c, _f, lat, lon, alt, p1 in listed] == [
            (c, pytest.approx(lat, abs=2e-7), pytest.approx(lon, abs=2e-7), pytest.approx(alt), p1)
            for _f, c, p1, _p2, _p3, _p4, lat, lon, alt in WPL_ROWS], mp.output()

        # MAVProxy ends a `wp list` without a MISSION_ACK: the link stays busy until PX4's 5 s
        # timeout, and a `wp clear` now is refused, with a STATUSTEXT MAVProxy shows.
        mp.send("wp clear")
        mp.wait_for("AP: WPM: IGN CLEAR CMD: Busy", 3.0)
        gcs.flush()
        count = gcs.count()
        assert count is not None and count.count == len(WPL_ROWS), mp.output()
        gcs.mav.mission_ack_send(gcs.target, 1, M.MAV_MISSION_ACCEPTED, 0)
        elapsed_s = time.monotonic() - t0
        assert elapsed_s < MAVPROXY_BUDGET_S, (elapsed_s, mp.output())
    finally:
        mp.close()
