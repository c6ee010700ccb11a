"""Simulated ADS-B (sim.emulator.traffic): what the emulated receivers forward is what the
companion's converter (companion.adsb) reads back as the scenario's obstacles; noise is one
per broadcast, dropouts per receiver (pure: fake links, no sockets)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from companion.adsb import AdsbSettings, AdsbTraffic
from companion.config import FleetInfo
from companion.scenario import load_scenario
from sim.emulator.geo import PX4_SITL_HOME
from sim.emulator.traffic import Traffic, TrafficConfig, icao_of

SCENARIO = load_scenario("config/scenarios/paper_keeping.toml")


@dataclass
class _Link:
    is_down: bool = False
    got: list = field(default_factory=list)

    def send(self, msg: object) -> None:
        self.got.append(msg)


@dataclass
class _Vehicle:
    links: list = field(default_factory=lambda: [_Link()])


def _fields(msg: object) -> dict[str, object]:
    d = msg.to_dict()  # type: ignore[attr-defined]
    return {**d, "callsign": d["callsign"]}


def test_the_companion_reads_the_broadcast_back_as_the_scenarios_obstacles() -> None:
    traffic = Traffic(SCENARIO, PX4_SITL_HOME)
    traffic.go(1000.0)
    now = 1012.5
    truth = SCENARIO.obstacles_at(12.5)
    reader = AdsbTraffic(AdsbSettings(), FleetInfo(name="f").origin)
    for k, msg in enumerate(traffic.messages(now)):
        track = reader.offer(_fields(msg), now)
        assert track is not None and track.id == f"adsb-{icao_of(k):06x}"
        assert np.allclose(track.centre_ned_m, truth.centre_ned_m[k], atol=0.05)
        assert np.allclose(track.velocity_ned_mps, truth.velocity_ned_mps[k], atol=0.01)
    assert msg.callsign == "OBSTACLE"  # type: ignore[attr-defined]  (8 characters)


def test_before_the_go_the_aircraft_sit_at_their_starts() -> None:
    msgs = Traffic(SCENARIO, PX4_SITL_HOME).messages(5.0)
    assert all(m.hor_velocity == 0 and m.ver_velocity == 0 for m in msgs)


def test_noise_is_one_per_broadcast_and_drops_per_receiver() -> None:
    traffic = Traffic(SCENARIO, PX4_SITL_HOME, TrafficConfig(rate_hz=1.0, noise_m=5.0,
                                                             drop=0.3, seed=4))
    traffic.go(0.0)
    vehicles = [_Vehicle(), _Vehicle()]
    for k in range(400):
        traffic.service(100.0 + k, vehicles)
    assert traffic.broadcasts == 400
    got = [[m.lat for m in v.links[0].got] for v in vehicles]
    received = [len(g) / (400 * len(SCENARIO.obstacles)) for g in got]
    assert all(abs(r - 0.7) < 0.05 for r in received), received  # 800 draws each: 3 sigma 0.05
    assert set(got[0]) & set(got[1])  # the same broadcast heard by both: identical positions


def test_the_noise_has_the_asked_spread() -> None:
    traffic = Traffic(SCENARIO, PX4_SITL_HOME, TrafficConfig(noise_m=5.0, seed=1))
    reader = AdsbTraffic(AdsbSettings(publish_hz=50.0, jump_m=1e4, position_gain=1.0),
                         FleetInfo(name="f").origin)
    north = []
    for k in range(300):
        track = reader.offer(_fields(traffic.messages(0.0)[0]), 10.0 + k)
        north.append(track.centre_ned_m[0] - SCENARIO.obstacles[0].start[0])
    assert abs(float(np.std(north)) - 5.0) < 0.7  # 300 draws: 3 sigma of the std ~0.6


def test_a_link_that_is_down_gets_nothing() -> None:
    traffic = Traffic(SCENARIO, PX4_SITL_HOME)
    vehicle = _Vehicle([_Link(is_down=True)])
    traffic.service(0.0, [vehicle])
    assert vehicle.links[0].got == [] and traffic.sent == 0


@pytest.mark.parametrize("config", [TrafficConfig(rate_hz=0.0), TrafficConfig(drop=1.0),
                                    TrafficConfig(noise_m=math.nan), TrafficConfig(emitter_type=20)])
def test_bad_settings_are_refused(config: TrafficConfig) -> None:
    with pytest.raises(ValueError):
        Traffic(SCENARIO, PX4_SITL_HOME, config)


@pytest.mark.parametrize(("argv", "says"), [
    (["--obstacles", "adsb"], "needs --scenario"),
    (["--obstacles", "adsb", "--scenario", "config/scenarios/short_keeping.toml",
      "--adsb-wait-go"], "needs --control-stdin"),
    (["--obstacles", "adsb", "--scenario", "config/scenarios/short_keeping.toml",
      "--adsb-drop", "1"], "drop"),
])
def test_the_emulator_cli_refuses_traffic_it_cannot_fly(argv: list[str], says: str,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from sim.emulator.cli import main

    assert main(argv) == 2
    assert says in capsys.readouterr().err
