"""ADS-B over a real MAVSDK link: two emulated PX4s forward a scenario's obstacles as
ADSB_VEHICLE (sim.emulator.traffic), two companions' feeds (companion.traffic, MAVSDK's
``mavlink_direct``, as the daemon subscribes) read them, and the bus they share carries one
track per broadcast at the scenario's positions."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from companion import mavsdk_compat
from companion.adsb import AdsbSettings
from companion.config import FleetInfo
from companion.link import VehicleLink
from companion.scenario import load_scenario
from companion.schema import ObstacleTrack
from companion.traffic import AdsbFeed
from sim.emulator.traffic import TrafficConfig
from sim.testkit import EmulatedFleet

pytestmark = pytest.mark.timeout(90)
SCENARIO = "config/scenarios/short_keeping.toml"


def test_two_vehicles_hearing_one_aircraft_put_one_track_per_broadcast_on_the_bus() -> None:
    scenario = load_scenario(SCENARIO)
    origin = FleetInfo(name="f").origin

    async def listen() -> tuple[list[ObstacleTrack], list[AdsbFeed], float]:
        with EmulatedFleet(count=2, scenario=SCENARIO, gcs=False,
                           adsb=TrafficConfig(rate_hz=2.0, noise_m=5.0, seed=3)) as fleet:
            links = [await VehicleLink.connect(v.mavsdk_url, timeout_s=20.0) for v in fleet]
            feeds = [AdsbFeed(AdsbSettings(), origin, 10.0, (i, 2)) for i in range(2)]
            for feed, link in zip(feeds, links):
                feed.attach(mavsdk_compat.direct_plugin(link.direct))  # as the daemon does
            t0 = time.time()
            fleet.start_traffic(t0)
            bus: dict[str, float] = {}
            tracks: list[ObstacleTrack] = []

            def publish(track: ObstacleTrack) -> None:
                if bus.get(track.id) != track.t_meas_s:  # the view's duplicate rule
                    bus[track.id] = track.t_meas_s
                    tracks.append(track)
            try:
                while time.time() < t0 + 6.0:  # the control loop's ticks
                    await asyncio.sleep(0.05)
                    for feed in feeds:
                        feed.drain(None, bus.get, publish)
            finally:
                for feed, link in zip(feeds, links):
                    feed.close()
                    await link.close()
            return tracks, feeds, t0

    tracks, feeds, t0 = asyncio.run(listen())
    received = [f.received for f in feeds]
    assert min(received) >= 10, received  # 2 Hz for 6 s, heard by both
    assert {t.id for t in tracks} == {"adsb-adb000"}
    # One track per broadcast: the owner's, none from the other receiver.
    gaps = np.diff([t.t_meas_s for t in tracks])
    assert len(tracks) >= 10 and gaps.min() > 0.4, gaps
    assert sum(f.traffic.counts["published"] for f in feeds) == len(tracks)
    truth = [scenario.obstacles_at(t.t_meas_s - t0).centre_ned_m[0] for t in tracks]
    errors = np.linalg.norm(np.array([t.centre_ned_m for t in tracks]) - truth, axis=1)
    # 5 m per axis (3D rms 8.7 m) plus up to 20 ms of quantised time at 5 m/s
    assert np.median(errors) < 15.0 and errors.max() < 30.0, errors
    assert all(t.velocity_ned_mps == (0.0, -5.0, 0.0) or
               np.allclose(t.velocity_ned_mps, (0.0, -5.0, 0.0), atol=0.01) for t in tracks[1:])
