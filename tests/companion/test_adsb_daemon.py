"""The daemon's ADS-B glue (Daemon._drain_adsb): a report PX4 forwarded goes into the daemon's
own view (so it is avoided at once) and onto the bus, from the aircraft's owner among the
fleet's live vehicles only (fake link and bus, as test_commands_daemon)."""

from __future__ import annotations

import json
import time

import numpy as np

from companion.adsb import AdsbSettings
from companion.config import load_config
from companion.daemon import Daemon
from companion.link import FrameMap, OwnState
from companion.schema import SCHEMA_VERSION, ObstacleTrack, VehicleState
from companion.traffic import AdsbFeed
from tests.companion.test_adsb import adsb
from tests.companion.test_commands_daemon import EXAMPLE, _Bus, _Link


def _daemon(vehicle: int) -> tuple[Daemon, _Bus]:
    d = Daemon(load_config(EXAMPLE, vehicle))
    link, bus = _Link(), _Bus(d.cfg.fleet.name)
    d.link, d.bus = link, bus  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    link.own = OwnState(time.time(), np.array([0.0, 0.0, -10.0]), np.zeros(3))
    d.adsb = AdsbFeed(AdsbSettings(), d.cfg.fleet.origin, d.cfg.control.forget_s)
    return d, bus


def _hear(d: Daemon, icao: int) -> None:
    d.adsb.on_message(json.dumps(adsb(icao=icao, north_m=60.0, east_m=0.0)), time.time())


def _heard(d: Daemon, vehicle: int) -> None:
    """A fresh state of another vehicle of the fleet: it is live."""
    now = time.time()
    d.view.add_state(VehicleState(SCHEMA_VERSION, vehicle, now, (5.0 * vehicle, 0.0, -10.0),
                                  (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, -10.0),
                                  d.cfg.members.index(vehicle) if vehicle in d.cfg.members else 0,
                                  "OFFBOARD", True, 0, "flying"), now)


def test_alone_a_vehicle_owns_every_aircraft_and_avoids_it_at_once() -> None:
    d, bus = _daemon(0)
    _hear(d, 0xABC001)
    d._drain_adsb()
    puts = [(k, p) for k, p in bus.puts if isinstance(p, ObstacleTrack)]
    assert [k for k, _ in puts] == [bus.keys.obstacle("adsb-abc001")]
    assert len(d.view.obstacles_at(time.time())) == 1  # in its own view before any echo


def test_with_a_live_fleet_only_the_owner_publishes() -> None:
    ids = sorted(load_config(EXAMPLE, 0).fleet_formations)
    assert len(ids) >= 2, "the example fleet has several vehicles"
    icao = 0xABC000 + (len(ids) - (0xABC000 % len(ids)))  # owned by index 0
    assert icao % len(ids) == 0
    published = {}
    for vehicle in ids:
        d, bus = _daemon(vehicle)
        for other in ids:
            if other != vehicle:
                _heard(d, other)
        _hear(d, icao)
        d._drain_adsb()
        published[vehicle] = sum(isinstance(p, ObstacleTrack) for _, p in bus.puts)
    assert published == {v: int(v == ids[0]) for v in ids}
