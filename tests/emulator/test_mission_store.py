"""The emulator's mission manager on its own (sim/emulator/mission.py): what the conformance
suite cannot reach on one link, i.e. two links of one vehicle, the float encoding MAVProxy
falls back to, a whole 10,000-item mission, PX4's CRC for a measured plan, and the idle cost."""

from __future__ import annotations

import math
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M

from sim.emulator.mission import MAX_COUNT, RETRY_S, MissionManager, MissionStore, mission_crc32

G = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
LAT0, LON0 = 473977420, 85455940
GCS = (245, 190)


class Wire:
    """One link's manager with its output captured, driven on a hand-set clock."""

    def __init__(self, store: MissionStore, src: tuple[int, int] = GCS) -> None:
        self.out: list[Any] = []
        self.texts: list[str] = []
        self.src = src
        self.mgr = MissionManager(store, 1, self.out.append, lambda sev, text: self.texts.append(text))
        self.now_s = 0.0

    def feed(self, msg: Any) -> list[Any]:
        msg._header = M.MAVLink_header(msg.id, srcSystem=self.src[0], srcComponent=self.src[1])
        self.out.clear()
        self.mgr.handle(msg, self.now_s)
        return [m for m in self.out if m.get_type() != "MISSION_CURRENT"]


def waypoint(seq: int, lat: int, mission_type: int = 0) -> Any:
    return M.MAVLink_mission_item_int_message(1, 1, seq, G, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, math.nan,
                                              lat, LON0, 10, mission_type)


def test_crc_matches_the_id_px4_sitl_gave_a_measured_plan() -> None:
    items = [(G, M.MAV_CMD_NAV_TAKEOFF, 1, (0, 0, 0, math.nan), LAT0, LON0, 10),
             (G, M.MAV_CMD_NAV_WAYPOINT, 1, (1.5, 2.0, 3.0, -90), LAT0 + 1000, LON0, 12)]
    assert mission_crc32(items) == 0x8D29E631  # PX4 SITL's MISSION_ACK.opaque_id for this upload


def test_one_upload_at_a_time_over_all_links() -> None:
    store = MissionStore()
    gcs_link, api_link = Wire(store), Wire(store, (1, 191))
    assert [m.get_type() for m in gcs_link.feed(M.MAVLink_mission_count_message(1, 1, 2, 0))] == \
        ["MISSION_REQUEST_INT"]
    (ack,) = api_link.feed(M.MAVLink_mission_count_message(1, 1, 1, 0))
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_ERROR
    gcs_link.feed(waypoint(0, LAT0))
    (ack,) = gcs_link.feed(waypoint(1, LAT0 + 10))
    assert ack.type == M.MAV_MISSION_ACCEPTED and len(store.plans[0]) == 2
    (req,) = api_link.feed(M.MAVLink_mission_count_message(1, 1, 1, 0))  # free again
    assert req.get_type() == "MISSION_REQUEST_INT"


def test_float_items_after_an_unsupported_ack_as_mavproxy_falls_back() -> None:
    w = Wire(MissionStore())
    w.feed(M.MAVLink_mission_count_message(1, 1, 1, 0))
    (req,) = w.feed(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_UNSUPPORTED, 0))
    assert req.get_type() == "MISSION_REQUEST"
    item = M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                          0, 0, 0, 0, 47.3977, 8.5456, 10, 0)
    (ack,) = w.feed(item)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    w.feed(M.MAVLink_mission_request_list_message(1, 1, 0))
    (back,) = w.feed(M.MAVLink_mission_request_message(1, 1, 0, 0))
    assert back.get_type() == "MISSION_ITEM" and back.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert back.x == pytest.approx(47.3977, abs=1e-5)


def test_a_float_item_in_an_int_frame_is_unsupported_frame() -> None:
    w = Wire(MissionStore())
    w.feed(M.MAVLink_mission_count_message(1, 1, 1, 0))
    item = M.MAVLink_mission_item_message(1, 1, 0, G, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 47.3977, 8.5456,
                                          10, 0)
    (ack,) = w.feed(item)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED_FRAME


def test_a_whole_mission_of_capacity_is_stored_and_one_more_is_no_space() -> None:
    store = MissionStore()
    w = Wire(store)
    (ack,) = w.feed(M.MAVLink_mission_count_message(1, 1, MAX_COUNT[0] + 1, 0))
    assert ack.type == M.MAV_MISSION_NO_SPACE
    out = w.feed(M.MAVLink_mission_count_message(1, 1, MAX_COUNT[0], 0))
    for seq in range(MAX_COUNT[0]):
        assert out[-1].seq == seq
        out = w.feed(waypoint(seq, LAT0 + seq))
    assert out[-1].get_type() == "MISSION_ACK" and out[-1].type == M.MAV_MISSION_ACCEPTED
    assert len(store.plans[0]) == MAX_COUNT[0] and store.plans[0][-1].x == pytest.approx((LAT0 + 9999) * 1e-7)


def test_retry_and_timeout_run_on_the_clock() -> None:
    w = Wire(MissionStore())
    w.feed(M.MAVLink_mission_count_message(1, 1, 2, 0))
    w.out.clear()
    steps = 0
    while w.mgr.state != "idle":
        w.now_s += 0.004
        w.mgr.service(w.now_s)
        steps += 1
        assert steps < 2000
    requests = [m for m in w.out if m.get_type() == "MISSION_REQUEST_INT"]
    assert 5.0 <= w.now_s <= 5.01 and "Operation timeout" in w.texts
    assert len(requests) == pytest.approx(5.0 / (RETRY_S + 0.004), abs=1)


def test_idle_service_costs_about_a_function_call() -> None:
    """32 vehicles x 2 links call service() at 250 Hz, 16,000 calls a second: idle, it must
    cost no more than a few plain calls (a ratio, since this machine's load varies 10x)."""
    w = Wire(MissionStore())
    w.mgr.service(0.0)
    limit_s = 1.0

    def plain(now_s: float) -> bool:
        return now_s < limit_s and w.mgr.state == "idle"

    n = 50_000
    ratios = []
    for _ in range(3):
        t0 = time.perf_counter()
        for i in range(n):
            plain(0.5 * i / n)
        t1 = time.perf_counter()
        for i in range(n):
            w.mgr.service(0.5 * i / n)
        t2 = time.perf_counter()
        ratios.append((t2 - t1) / (t1 - t0))
    assert min(ratios) < 2.5, ratios  # measured 1.0-1.5 (0.8 us a call)


def test_random_mission_messages_never_raise_and_every_answer_packs() -> None:
    """Bad input from the network never crashes the vehicle: NaN, infinities, huge values,
    unknown plan types and commands, in any order, on two links sharing one store."""
    import random

    rng = random.Random(26)
    store = MissionStore()
    wires = [Wire(store), Wire(store, (1, 191))]
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    odd = [math.nan, math.inf, -math.inf, 3e38, -1.0, 0.0, 2.0, 4.0, 65535.5]
    frames = [0, 1, 2, 3, 5, 6, 10, 255]
    commands = [16, 19, 20, 21, 22, 80, 177, 178, 201, 5001, 5003, 5100, 9999]
    types = [0, 1, 2, 7, 255]

    def f() -> float:
        return rng.choice(odd) if rng.random() < 0.5 else rng.uniform(-1e3, 1e3)

    for _ in range(20_000):
        w = rng.choice(wires)
        w.now_s += rng.choice([0.0] * 5 + [0.004, 0.3, 6.0])
        # mostly what the transfer expects, so the items get as far as the parser
        seq = w.mgr._seq if rng.random() < 0.7 else rng.choice([0, 1, 63, 64, 9999, 65535])
        t = w.mgr.mission_type if rng.random() < 0.7 else rng.choice(types)
        kind = rng.choice([0, 1, 1, 1, 2, 2, 3, 3, 4, 5, 6, 7, 8])
        if kind == 0:
            msg = M.MAVLink_mission_count_message(1, 1, rng.choice([0, 1, 2, 3, 33, 65, 10001, 65535]), t)
        elif kind in (1, 2):
            msg = M.MAVLink_mission_item_int_message(1, 1, seq, rng.choice(frames), rng.choice(commands),
                                                     rng.randrange(2), rng.randrange(2), f(), f(), f(), f(),
                                                     rng.randrange(-2**31, 2**31), rng.randrange(-2**31, 2**31),
                                                     f(), t)
        elif kind == 3:
            msg = M.MAVLink_mission_item_message(1, 1, seq, rng.choice(frames), rng.choice(commands),
                                                 rng.randrange(2), rng.randrange(2), f(), f(), f(), f(), f(), f(),
                                                 f(), t)
        elif kind == 4:
            msg = M.MAVLink_mission_request_list_message(1, 1, t)
        elif kind == 5:
            msg = rng.choice([M.MAVLink_mission_request_int_message, M.MAVLink_mission_request_message])(
                1, 1, seq, t)
        elif kind == 6:
            msg = M.MAVLink_mission_ack_message(1, 1, rng.randrange(16), t)
        elif kind == 7:
            msg = M.MAVLink_mission_set_current_message(1, 1, seq)
        else:
            msg = M.MAVLink_mission_clear_all_message(1, 1, t)
        for reply in w.feed(msg):
            reply.pack(mav)
        w.mgr.service(w.now_s)
        for m in w.out:
            m.pack(mav)
    for plan in store.plans.values():
        assert len(plan) <= max(MAX_COUNT.values())
