"""Threats told to the ground station (companion.gcsreport): what is a threat, what is sent,
how often, and with which COLLISION fields."""

from __future__ import annotations

import numpy as np
import pytest

from companion.fleetview import FleetView
from companion.gcsreport import (
    MAV_COLLISION_SRC_ADSB,
    MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT,
    STATUSTEXT_PER_S_MAX,
    GcsReporter,
    GcsSettings,
    candidates_from,
    closest_approach,
    threats_in,
)
from companion.schema import SCHEMA_VERSION, ObstacleTrack, VehicleState

T = 1000.0
D_SAFE = 2.0


def view() -> FleetView:
    return FleetView([0, 1], 0, 0.05, 0.1, 1.5, 2.0, fleet="f")


def state(vid: int, pos, vel, formation: str = "") -> VehicleState:
    return VehicleState(SCHEMA_VERSION, vid, T, pos, vel, (0.0, 0.0, 0.0), (0.0, 0.0, -10.0),
                        vid, "OFFBOARD", True, 0, "flying", formation)


def test_closest_approach_of_straight_courses() -> None:
    t, miss = closest_approach(np.array([100.0, 3.0, 0.0]), np.array([-10.0, 0.0, 0.0]))
    assert t == pytest.approx(10.0) and np.allclose(miss, [0.0, 3.0, 0.0])
    t, _ = closest_approach(np.array([100.0, 0.0, 0.0]), np.array([10.0, 0.0, 0.0]))
    assert t == 0.0  # opening: the closest is now


def test_an_adsb_intruder_on_a_collision_course_is_a_threat_with_its_icao_address() -> None:
    v = view()
    v.add_obstacle(ObstacleTrack(SCHEMA_VERSION, "adsb-4b1805", T, (90.0, 1.0, -10.0),
                                 (-45.0, 0.0, 0.0), 15.0, "adsb"), T)
    v.add_obstacle(ObstacleTrack(SCHEMA_VERSION, "far", T, (0.0, 500.0, -10.0),
                                 (0.0, 1.0, 0.0), 5.0, "scenario"), T)
    own = np.array([0.0, 0.0, -10.0]), np.array([0.0, 0.0, 0.0])
    threats = threats_in(*own, candidates_from(v, T, D_SAFE, 10.0), 10.0)
    assert [t.key for t in threats] == ["f/adsb-4b1805"]
    t = threats[0]
    assert t.src == MAV_COLLISION_SRC_ADSB and t.mav_id == 0x4B1805 and t.collide
    assert t.t_cpa_s == pytest.approx(2.0) and t.horizontal_m == pytest.approx(1.0)
    # Beyond the threshold it is no threat yet.
    assert threats_in(*own, candidates_from(v, T, D_SAFE, 10.0), 1.5) == []


def test_members_of_the_own_formation_are_not_threats_other_vehicles_are() -> None:
    v = view()
    v.add_state(state(1, (5.0, 0.0, -10.0), (-5.0, 0.0, 0.0)), T)  # a member, closing fast
    v.add_state(state(7, (10.0, 0.5, -10.0), (-5.0, 0.0, 0.0)), T, fleet="g")  # another fleet
    own = np.array([0.0, 0.0, -10.0]), np.zeros(3)
    threats = threats_in(*own, candidates_from(v, T, D_SAFE, 10.0), 10.0)
    assert [(t.key, t.label, t.src) for t in threats] == [
        ("g/7", "g vehicle 7", MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT)]


def threat_at(key: str, t_cpa_s: float):
    from companion.gcsreport import Threat
    return Threat(key, key, 1, 42, t_cpa_s, 3.0, 1.0, False)


def test_statustext_once_then_rate_limited_collision_every_second_and_an_end() -> None:
    r = GcsReporter(GcsSettings(statustext_every_s=10.0, collision_every_s=1.0))
    accel = np.array([0.0, 2.0, 0.5])
    sent = []
    for k in range(80):  # 4 s at 20 Hz
        sent += [(k, n, f) for n, f in r.observe(T + k * 0.05, [threat_at("a", 8.0 - k * 0.05)], accel)]
    texts = [s for s in sent if s[1] == "STATUSTEXT"]
    collisions = [s for s in sent if s[1] == "COLLISION"]
    assert len(texts) == 1 and texts[0][2]["text"].startswith("Avoiding a: CPA in 8.0s")
    assert len(texts[0][2]["text"]) <= 50 and texts[0][2]["severity"] == 4
    assert len(collisions) == 4
    c = collisions[0][2]
    assert (c["src"], c["id"], c["action"], c["threat_level"]) == (1, 42, 3, 1)
    assert c["time_to_minimum_delta"] == pytest.approx(8.0)
    assert collisions[-1][2]["threat_level"] == 2  # within half the threshold: high
    # Over: one COLLISION of level NONE once it has been absent for a COLLISION interval.
    ends = [f for k in range(30) for n, f in r.observe(T + 4.0 + k * 0.05, [], accel)]
    assert len(ends) == 1 and ends[0]["threat_level"] == 0 and ends[0]["id"] == 42
    # Back at once: COLLISION again, but no new STATUSTEXT before its interval.
    again = r.observe(T + 6.0, [threat_at("a", 5.0)], accel)
    assert [n for n, _ in again] == ["COLLISION"]
    assert [n for n, _ in r.observe(T + 10.1, [threat_at("a", 2.0)], accel)].count("STATUSTEXT") == 1


def test_a_crowded_sky_is_no_text_flood() -> None:
    r = GcsReporter(GcsSettings())
    threats = [threat_at(f"t{i}", 5.0) for i in range(500)]
    out = r.observe(T, threats, np.zeros(3))
    assert sum(n == "STATUSTEXT" for n, _ in out) == STATUSTEXT_PER_S_MAX
    assert sum(n == "COLLISION" for n, _ in out) == 10
    assert sum(n == "STATUSTEXT" for n, _ in r.observe(T + 0.5, threats, np.zeros(3))) == 0


def test_vertical_avoidance_is_reported_as_ascend_or_descend() -> None:
    r = GcsReporter(GcsSettings())
    (name, c), *_ = r.observe(T, [threat_at("a", 3.0)], np.array([0.1, 0.0, -3.0]))
    assert name == "COLLISION" and c["action"] == 2


def test_settings_are_checked() -> None:
    import msgspec
    with pytest.raises(msgspec.ValidationError, match="ttc_threshold_s"):
        msgspec.convert({"ttc_threshold_s": 0.0}, GcsSettings)
    with pytest.raises(msgspec.ValidationError, match="component_url"):
        msgspec.convert({"component_url": "127.0.0.1:14580"}, GcsSettings)


def test_the_component_sender_speaks_mavlink_with_the_vehicles_ids() -> None:
    import socket

    from pymavlink.dialects.v20 import common as mavlink2

    from companion.gcsreport import ComponentSender

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(2.0)
        sender = ComponentSender(f"udpout:127.0.0.1:{sock.getsockname()[1]}", 4, 191)
        try:
            sender.send("STATUSTEXT", {"severity": 4, "text": "Avoiding x", "id": 0, "chunk_seq": 0})
            sender.send("COLLISION", {"src": 0, "id": 0xABCDEF, "action": 3, "threat_level": 2,
                                      "time_to_minimum_delta": 2.5, "altitude_minimum_delta": 1.0,
                                      "horizontal_minimum_delta": 3.0})
            mav = mavlink2.MAVLink(None)
            got = [mav.parse_char(sock.recv(512)) for _ in range(2)]
        finally:
            sender.close()
    assert [m.get_type() for m in got] == ["STATUSTEXT", "COLLISION"]
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (4, 191) for m in got)
    assert got[0].text == "Avoiding x" and got[1].id == 0xABCDEF
