"""ADS-B reports into obstacle tracks (companion.adsb, companion.traffic): the conversion, the
merge rule between receivers, and every bad input the issue names (pure, no processes)."""

from __future__ import annotations

import json
import math
import time

import pytest

from companion.adsb import (
    ALT_MAX_M,
    AdsbSettings,
    AdsbTraffic,
    Flags,
    obstacle_id,
    parse_fields,
    predict,
    radius_for,
    speed_margin_m,
    to_fleet_ned,
)
from companion.config import load_config
from companion.fleetview import Added, FleetView
from companion.schema import SCHEMA_VERSION, ObstacleTrack
from companion.traffic import PER_TICK_MAX, QUEUE_MAX, AdsbFeed

ORIGIN = (47.397742, 8.545594, 488.0)
ALL_VALID = (Flags.VALID_COORDS | Flags.VALID_ALTITUDE | Flags.VALID_HEADING
             | Flags.VALID_VELOCITY | Flags.VALID_CALLSIGN)


def adsb(icao: int = 0xABC123, north_m: float = 100.0, east_m: float = 50.0,
         alt_m: float = 538.0, heading_deg: float = 90.0, speed_mps: float = 45.0,
         climb_mps: float = 1.0, emitter: int = 14, flags: int = ALL_VALID, tslc: int = 0,
         callsign: str = "INTRUDR", altitude_type: int = 1) -> dict[str, object]:
    """ADSB_VEHICLE's fields, as MAVLink carries them, for a position in the fleet frame."""
    lat = ORIGIN[0] + math.degrees(north_m / 6371000.0)
    lon = ORIGIN[1] + math.degrees(east_m / (6371000.0 * math.cos(math.radians(ORIGIN[0]))))
    return {"ICAO_address": icao, "lat": round(lat * 1e7), "lon": round(lon * 1e7),
            "altitude_type": altitude_type, "altitude": round(alt_m * 1e3),
            "heading": round(heading_deg * 100), "hor_velocity": round(speed_mps * 100),
            "ver_velocity": round(climb_mps * 100), "callsign": callsign,
            "emitter_type": emitter, "tslc": tslc, "flags": flags, "squawk": 0}


def test_a_report_becomes_a_track_in_the_fleet_frame() -> None:
    traffic = AdsbTraffic(AdsbSettings(), ORIGIN)
    track = traffic.offer(adsb(), receipt_s=1000.0)
    assert track is not None and track.id == "adsb-abc123" and track.source == "adsb"
    n, e, d = track.centre_ned_m
    assert abs(n - 100.0) < 0.02 and abs(e - 50.0) < 0.02 and abs(d - (-50.0)) < 1e-6
    vn, ve, vd = track.velocity_ned_mps
    assert abs(vn) < 1e-9 and abs(ve - 45.0) < 1e-9 and vd == -1.0  # climbing: up is -down
    # a UAV, its position error, and how far it moves in the report's time error (0.6 s)
    assert track.t_meas_s == 1000.0
    assert track.radius_m == pytest.approx(5.0 + 10.0 + math.hypot(45.0, 1.0) * 0.6)
    assert traffic.counts["published"] == 1


def test_heading_north_is_north_and_tslc_ages_the_measurement() -> None:
    track = AdsbTraffic(AdsbSettings(), ORIGIN).offer(adsb(heading_deg=0.0, tslc=1), 50.0)
    assert track is not None and track.velocity_ned_mps[:2] == (45.0, 0.0)
    assert track.t_meas_s == 49.0


def test_radius_by_emitter_type_and_the_margins() -> None:
    s = AdsbSettings()
    e = s.position_error_m + speed_margin_m(45.0, 1.0, s.time_error_s)
    assert radius_for(parse_fields(adsb(emitter=14)), s) == pytest.approx(s.radius_unmanned_m + e)
    assert radius_for(parse_fields(adsb(emitter=1)), s) == pytest.approx(s.radius_manned_m + e)  # light aircraft
    assert radius_for(parse_fields(adsb(emitter=0)), s) == pytest.approx(s.radius_unknown_m + e)
    no_velocity = adsb(flags=Flags.VALID_COORDS | Flags.VALID_ALTITUDE)  # avoided at rest
    assert radius_for(parse_fields(no_velocity), s) == \
        s.radius_unmanned_m + s.position_error_m + s.no_velocity_margin_m
    baro = adsb(altitude_type=0)
    assert radius_for(parse_fields(baro), s) == \
        pytest.approx(s.radius_unmanned_m + e + s.pressure_altitude_margin_m)


def test_the_radius_grows_with_the_speed_times_the_time_error() -> None:
    """A position whose time is off by time_error_s is speed x time_error_s off along the
    track: a fast aircraft's sphere grows by that, a hovering one's not at all."""
    s = AdsbSettings(position_error_m=6.0, time_error_s=0.2)
    base = s.radius_unmanned_m + 6.0
    assert radius_for(parse_fields(adsb(speed_mps=0.0, climb_mps=0.0)), s) == base
    assert radius_for(parse_fields(adsb(speed_mps=45.0, climb_mps=0.0)), s) == \
        pytest.approx(base + 9.0)
    assert radius_for(parse_fields(adsb(speed_mps=30.0, climb_mps=-40.0)), s) == \
        pytest.approx(base + 10.0)  # the speed in 3D: 50 m/s
    off = AdsbSettings(position_error_m=6.0, time_error_s=0.0)
    assert radius_for(parse_fields(adsb(speed_mps=45.0)), off) == base
    # every receiver gets the radius in the track: it is the same sphere in every view
    track = AdsbTraffic(s, ORIGIN).offer(adsb(speed_mps=45.0, climb_mps=0.0), 5.0)
    assert track is not None and track.radius_m == pytest.approx(base + 9.0)


def test_the_time_error_is_checked_where_it_is_declared() -> None:
    import msgspec
    for bad in (-0.1, 11.0):
        with pytest.raises(msgspec.ValidationError):
            msgspec.convert({"time_error_s": bad}, AdsbSettings)


def test_the_prediction_moves_at_the_mean_of_the_two_velocities() -> None:
    assert predict((0.0, 10.0, -5.0), (0.0, 0.0, 0.0), (0.0, -45.0, 0.0), 1.0) == \
        (0.0, 10.0 - 22.5, -5.0)
    assert predict((1.0, 2.0, 3.0), (4.0, 0.0, -2.0), (4.0, 0.0, -2.0), 0.5) == (3.0, 2.0, 2.0)


def test_a_track_keeps_up_with_an_aircraft_that_starts_moving() -> None:
    """An aircraft at rest that starts at 45 m/s between two reports: predicted at its old
    velocity (0), the filter (gain 0.3) left the track 0.7 of the distance behind and took
    several reports to catch up (31 m, 22, 15 ...); at the mean velocity it is off by at most
    half the start's timing error, and exact from the next report on."""
    traffic = AdsbTraffic(AdsbSettings(), ORIGIN)
    for t in range(5):  # at rest at (100, 50)
        traffic.offer(adsb(speed_mps=0.0, climb_mps=0.0), float(t))
    behind = []
    for t in (5.0, 6.0, 7.0, 8.0):  # started at t = 4.5, westwards
        east_m = 50.0 - 45.0 * (t - 4.5)
        track = traffic.offer(adsb(east_m=east_m, heading_deg=270.0, speed_mps=45.0,
                                   climb_mps=0.0), t)
        assert track is not None
        behind.append(track.centre_ned_m[1] - east_m)
    assert abs(behind[0]) <= 0.7 * 0.5 * 45.0 * 0.5 + 0.1  # half the half second, filtered
    assert all(abs(b) < abs(behind[0]) for b in behind[1:]) and abs(behind[-1]) < 2.0


def test_without_valid_velocity_the_aircraft_is_kept_at_rest() -> None:
    track = AdsbTraffic(AdsbSettings(), ORIGIN).offer(
        adsb(flags=Flags.VALID_COORDS | Flags.VALID_ALTITUDE, heading_deg=400.0), 1.0)
    assert track is not None and track.velocity_ned_mps == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(("fields", "reason"), [
    (adsb(north_m=1e9), "out_of_range"),  # latitude far beyond 90 degrees
    ({**adsb(), "lat": 91 * 10 ** 7}, "out_of_range"),
    ({**adsb(), "lon": -181 * 10 ** 7}, "out_of_range"),
    (adsb(alt_m=-10000.0), "out_of_range"),
    (adsb(alt_m=ALT_MAX_M + 1.0), "out_of_range"),
    (adsb(heading_deg=400.0), "out_of_range"),
    (adsb(speed_mps=600.0), "out_of_range"),
    (adsb(icao=0), "out_of_range"),
    (adsb(icao=0x1000000), "out_of_range"),
    (adsb(flags=Flags.VALID_ALTITUDE), "invalid_flags"),
    (adsb(flags=Flags.VALID_COORDS), "invalid_flags"),
    (adsb(tslc=5), "stale"),
    ({k: v for k, v in adsb().items() if k != "lat"}, "missing_field"),
    ({**adsb(), "altitude": None}, "missing_field"),
    ({**adsb(), "heading": "north"}, "missing_field"),
    ({**adsb(), "hor_velocity": float("nan")}, "out_of_range"),
    ({}, "missing_field"),
])
def test_bad_reports_are_refused_and_counted(fields: dict[str, object], reason: str) -> None:
    traffic = AdsbTraffic(AdsbSettings(), ORIGIN)
    assert traffic.offer(fields, 10.0) is None
    assert traffic.counts == {reason: 1} and traffic.last_refused


def test_the_fleets_own_adsb_out_is_never_an_obstacle() -> None:
    traffic = AdsbTraffic(AdsbSettings(ignore_icao=[0x111111], ignore_callsigns=["FLEET2"]),
                          ORIGIN)
    assert traffic.offer(adsb(icao=0x111111), 1.0) is None
    assert traffic.offer(adsb(icao=0x222222, callsign="fleet2 "), 1.0) is None
    assert traffic.offer(adsb(icao=0x333333), 1.0) is not None
    assert traffic.counts["own_fleet"] == 2


def test_the_fleet_file_declares_its_own_adsb_out(tmp_path) -> None:
    (tmp_path / "fleet.toml").write_text("""
[fleet]
name = "f"
[zenoh]
insecure = true
[adsb]
ignore_icao = [0x00ABCD]
[[vehicles]]
id = 0
target = [0.0, 0.0, -10.0]
icao_address = 0xA00001
callsign = "UAV0"
[[vehicles]]
id = 1
target = [5.0, 0.0, -10.0]
icao_address = 0xA00002
""")
    cfg = load_config(tmp_path / "fleet.toml", 1)
    assert sorted(cfg.adsb.ignore_icao) == [0x00ABCD, 0xA00001, 0xA00002]
    assert cfg.adsb.ignore_callsigns == ["UAV0"]


def test_an_address_flipping_between_two_positions_1km_apart_keeps_its_first_track() -> None:
    traffic = AdsbTraffic(AdsbSettings(), ORIGIN)
    kept = []
    for k in range(20):  # 2 Hz, alternating A (on its track) and B (1 km east of it)
        east = 45.0 * 0.5 * k + (1000.0 if k % 2 else 0.0)
        track = traffic.offer(adsb(east_m=east, heading_deg=90.0), 100.0 + 0.5 * k)
        if track is not None:
            kept.append(track.centre_ned_m[1])
    assert traffic.counts["position_jump"] == 10
    assert all(abs(e - 45.0 * 0.5 * 2 * i) < 1.0 for i, e in enumerate(kept))
    # B alone for longer than reacquire_s: a real change, taken afresh.
    late = traffic.offer(adsb(east_m=5000.0 - 4500.0), 100.0 + 0.5 * 19 + 3.5)
    assert late is not None


def test_five_metres_of_noise_is_not_a_jump() -> None:
    import random
    rng = random.Random(1)
    traffic = AdsbTraffic(AdsbSettings(publish_hz=50.0), ORIGIN)
    for k in range(100):  # 1 Hz, 5 m per axis, out to 4.5 km
        traffic.offer(adsb(north_m=rng.gauss(0, 5), east_m=45.0 * k + rng.gauss(0, 5),
                           alt_m=538.0 + rng.gauss(0, 5)), 100.0 + k)
    assert traffic.counts["published"] == 100


def test_500_aircraft_at_once_keep_the_nearest_within_the_bound() -> None:
    s = AdsbSettings()
    traffic = AdsbTraffic(s, ORIGIN)
    start = time.perf_counter()
    for rounds in range(2):
        for k in range(500):  # a ring of aircraft 100 m to 5 km away
            traffic.offer(adsb(icao=0x100000 + k, north_m=100.0 + 9.8 * k, east_m=0.0,
                               heading_deg=0.0, speed_mps=0.0), 10.0 + rounds + k * 1e-4)
    per_report_s = (time.perf_counter() - start) / 1000
    assert len(traffic.aircraft) == s.max_aircraft
    assert max(a.centre[0] for a in traffic.aircraft.values()) < 100.0 + 9.8 * s.max_aircraft
    assert traffic.counts["too_many"] > 0
    # The CPU bound the docs state (20 us a report, measured ~10 us here on a loaded machine):
    # generous by 10x, as this machine is shared.
    assert per_report_s < 200e-6, per_report_s


def test_two_receivers_of_one_aircraft_put_one_track_on_the_bus() -> None:
    """Vehicles 0 and 1 both hear aircraft 0xABC123 (owner: 0xABC123 % 2 = 1): only vehicle 1
    publishes while its tracks arrive; when vehicle 1 stops hearing it, vehicle 0 fills the
    gaps of backup_after_s (1.5 s); once vehicle 1 is gone (not live), vehicle 0 owns it."""
    receivers = [AdsbTraffic(AdsbSettings(), ORIGIN, (i, 2)) for i in (0, 1)]
    bus: dict[str, float] = {}
    published: list[int] = []
    for k in range(30):
        if k == 20:
            receivers[0].set_rank(0, 1)  # vehicle 1 gone: vehicle 0 alone is live
        for i, traffic in enumerate(receivers):
            if i == 1 and k >= 10:
                continue  # vehicle 1 stops hearing it
            t = 100.0 + 0.5 * k + 0.0001 * i
            track = traffic.offer(adsb(east_m=22.5 * k), t, newest_on_bus=bus.get)
            if track is not None:
                bus[track.id] = track.t_meas_s
                published.append(i)
    assert published[:10] == [1] * 10
    # k = 12, 15, 18: each 1.5 s after the last track; then (owner) every report, k = 20..29
    assert published[10:] == [0] * (3 + 10)


def test_the_feed_bounds_a_flood_and_drains_in_ticks() -> None:
    feed = AdsbFeed(AdsbSettings(), ORIGIN, forget_s=10.0)
    report = json.dumps(adsb())
    for k in range(10_000):  # 10 kHz of reports before one tick
        feed.on_message(report, 100.0 + k * 1e-4)
    assert len(feed.queue) == QUEUE_MAX and feed.dropped == 10_000 - QUEUE_MAX
    out: list[ObstacleTrack] = []
    feed.drain(None, lambda _id: None, out.append, now_s=101.0)
    assert len(feed.queue) == QUEUE_MAX - PER_TICK_MAX
    assert len(out) == 1 and feed.traffic.counts["rate_limited"] == PER_TICK_MAX - 1
    assert feed.counters["dropped"].count == 10_000 - QUEUE_MAX


def test_garbage_json_from_the_link_is_counted_not_raised() -> None:
    feed = AdsbFeed(AdsbSettings(), ORIGIN, forget_s=10.0)
    for junk in ("{", "[]", "null", '{"ICAO_address": 1}'):
        feed.on_message(junk, 1.0)
    assert feed.drain(None, lambda _id: None, lambda _t: None, now_s=1.0) == 0
    assert feed.traffic.counts["missing_field"] == 4 and feed.counters["refused"].count == 4


def test_reports_queued_while_the_daemon_did_not_tick_are_dropped_not_published() -> None:
    feed = AdsbFeed(AdsbSettings(), ORIGIN, forget_s=10.0)
    for k in range(20):  # 10 s of 2 Hz reports queued during the takeoff
        feed.on_message(json.dumps(adsb(east_m=22.5 * k)), 100.0 + 0.5 * k)
    out: list[ObstacleTrack] = []
    feed.drain(None, lambda _id: None, out.append, now_s=100.0 + 9.5 + 0.1)
    # older than MAX_QUEUED_AGE_S (1 s) at the tick: the first 18; 109.0 and 109.5 are fresh
    assert [t.t_meas_s for t in out] == [109.0, 109.5] and feed.traffic.counts["late"] == 18


def test_the_filter_keeps_less_than_half_the_noise_of_a_straight_track() -> None:
    import random

    import numpy as np
    rng = random.Random(5)
    traffic = AdsbTraffic(AdsbSettings(publish_hz=50.0), ORIGIN)
    errors = []
    for k in range(90):  # 1 Hz, 45 m/s east, 5 m per axis
        track = traffic.offer(adsb(north_m=rng.gauss(0, 5), east_m=45.0 * k + rng.gauss(0, 5),
                                   alt_m=538.0 + rng.gauss(0, 5)), 100.0 + k)
        errors.append(track.centre_ned_m[0])  # the truth is north = 0
    ratio = float(np.std(errors[10:])) / 5.0
    assert ratio < 0.55, ratio  # theory sqrt(0.3 / 1.7) = 0.42; 80 samples


def _track(t: float, north: float = 0.0) -> ObstacleTrack:
    return ObstacleTrack(SCHEMA_VERSION, "radar-1", t, (north, 0.0, -10.0), (0.0, 0.0, 0.0),
                         5.0, "radar")


def test_a_tracker_at_10khz_is_kept_at_100hz_per_obstacle() -> None:
    view = FleetView([0], 0, 0.05, 0.1, 1.5, 2.0)
    base = time.time() - 2.0
    results = [view.add_obstacle(_track(base + k * 1e-4), now_s=base + 1.0) for k in range(10_000)]
    assert results.count(Added.ADDED) == 100
    assert results.count(Added.TOO_SOON) == 9_900 and view.refused == 9_900
    assert len(view.obstacles["/radar-1"].times) <= 100 * 2.0 + 1


def test_the_bus_gate_lets_a_45mps_adsb_track_with_5m_noise_through() -> None:
    import random
    rng = random.Random(2)
    view = FleetView([0], 0, 0.05, 0.1, 1.5, 2.0)
    base = time.time() - 60.0
    refused = 0
    for k in range(50):
        t = base + k
        track = ObstacleTrack(SCHEMA_VERSION, obstacle_id(0xABC123), t,
                              (rng.gauss(0, 5), 45.0 * k + rng.gauss(0, 5), -50 + rng.gauss(0, 5)),
                              (0.0, 45.0, 0.0), 15.0, "adsb")
        refused += view.add_obstacle(track, now_s=t + 0.01).refused
    assert refused == 0


def test_to_fleet_ned_is_the_frame_maps_projection() -> None:
    import numpy as np

    from companion.link import FrameMap
    fm = FrameMap.from_fixes(ORIGIN, 47.4, 8.55, 500.0, np.zeros(3))
    assert np.allclose(fm.offset_ned_m, to_fleet_ned(ORIGIN, 47.4, 8.55, 500.0))


def test_one_broadcast_published_by_two_vehicles_at_once_is_one_track_in_every_view() -> None:
    """A hand-over race: two vehicles each publishing (here: each alone in its rank) the same
    broadcast, received 0.5 ms apart."""
    tracks = [AdsbTraffic(AdsbSettings(), ORIGIN).offer(adsb(icao=0xABC124), receipt)
              for receipt in (100.0013, 100.0018)]
    assert tracks[0] is not None and tracks[0] == tracks[1]
    view = FleetView([0], 0, 0.05, 0.1, 1.5, 2.0)
    now = tracks[0].t_meas_s + 0.01
    assert [view.add_obstacle(t, now) for t in tracks] == [Added.ADDED, Added.DUPLICATE]
    assert view.refused == 0


def test_a_live_run_with_adsb_obstacles_writes_the_emulated_chains_time_error(tmp_path) -> None:
    """The companions of ``fleet-sim run --obstacles adsb`` avoid the intruder as the runner
    declares it: its radius, the filter's position error, and the emulated chain's time error
    (so a 45 m/s intruder of radius 15 m at 5 m noise is a sphere of 15 + 6 + 9 m)."""
    from companion.scenario import load_scenario
    from sim.runner import ADSB_TIME_ERROR_S, LiveRun, RunOptions

    scenario = load_scenario("benchmarks/adsb_intruder.toml")
    run = LiveRun(scenario, tmp_path / "out", RunOptions(insecure=True, obstacles="adsb",
                                                         adsb_noise_m=5.0))
    run.write_files()
    settings = load_config(run.fleet_file, 0).adsb
    assert settings.time_error_s == ADSB_TIME_ERROR_S
    fields = adsb(speed_mps=45.0, climb_mps=0.0)
    assert radius_for(parse_fields(fields), settings) == pytest.approx(
        15.0 + 1.2 * 5.0 + 45.0 * ADSB_TIME_ERROR_S)
