"""The external tracker example (companion.tracker): feed lines in, tracks out, bad lines and
floods counted (pure: the bus is a list)."""

from __future__ import annotations

import pytest

from companion.schema import ObstacleTrack
from companion.tracker import Tracker, parse_line, replay_csv


def test_a_line_is_a_track_in_the_fleet_frame() -> None:
    t = parse_line("radar-1,100.5,10,20,-30,1,2,3,4.5,radar", now_s=101.0)
    assert (t.id, t.t_meas_s, t.centre_ned_m, t.velocity_ned_mps, t.radius_m, t.source) == \
        ("radar-1", 100.5, (10.0, 20.0, -30.0), (1.0, 2.0, 3.0), 4.5, "radar")
    assert parse_line("cam,,0,0,0,0,0,0,1", now_s=7.0).t_meas_s == 7.0


@pytest.mark.parametrize("line", [
    "a/b,1,0,0,0,0,0,0,1",  # no key chunk
    "a,1,0,0,0,0,0,0,0",  # radius 0
    "a,1,0,0,0,0,0,0,20000",
    "a,1,nan,0,0,0,0,0,1",
    "a,1,0,0,0,400,0,0,1",  # 400 m/s
    "a,500,0,0,0,0,0,0,1",  # in the future
    "a,1,0,0",
    "a,1,x,0,0,0,0,0,1",
])
def test_bad_lines_are_refused_and_counted(line: str) -> None:
    out: list[ObstacleTrack] = []
    tracker = Tracker("f", lambda key, track: out.append(track))
    assert tracker.feed(line, now_s=100.0) is None
    assert out == [] and tracker.counts == {"refused": 1} and tracker.bad.count == 1


def test_a_10khz_feed_is_thinned_to_max_hz_per_obstacle() -> None:
    keys: list[str] = []
    tracker = Tracker("f", lambda key, track: keys.append(key), max_hz=20.0)
    for k in range(10_000):  # one second at 10 kHz, two obstacles interleaved
        tracker.feed(f"o{k % 2},{100.0 + k * 1e-4},0,0,-10,0,0,0,2", now_s=101.0)
    assert keys.count("fleet/f/obstacles/o0") == 20 and keys.count("fleet/f/obstacles/o1") == 20
    assert tracker.counts["thinned"] == 10_000 - 40


def test_a_csv_file_is_replayed_on_its_own_times() -> None:
    clock = [1000.0]
    out: list[ObstacleTrack] = []
    lines = ["id,t_s,north_m,east_m,down_m,vn_mps,ve_mps,vd_mps,radius_m",
             "o,0.0,0,0,-10,1,0,0,2", "o,0.5,0.5,0,-10,1,0,0,2", "o,1.0,1,0,-10,1,0,0,2"]
    replay_csv(lines, Tracker("f", lambda key, track: out.append(track)), lambda: False,
               clock=lambda: clock[0], sleep=lambda s: clock.__setitem__(0, clock[0] + s))
    assert [t.t_meas_s for t in out] == [1000.0, 1000.5, 1001.0]
