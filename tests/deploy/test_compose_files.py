"""The compose fleet's files agree with each other: config/fleet/compose_<S>.toml flies
config/scenarios/<S>.toml (same ids, starts, targets, limits, strategy, arrival radius, the
scenario's tick rate), waits for mission control's go, and joins the bus through the router
that docker/compose.yaml starts; the compose file runs one companion per vehicle of it.
Nothing is started here (the flight is tests/deploy/test_compose_flight.py).
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from companion.config import load_config
from companion.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = (ROOT / "docker" / "compose.yaml").read_text()
SCENARIOS = ["paper_keeping", "short_keeping"]


def _router_endpoint() -> str:
    match = re.search(r'"fleet-sim", "router", "--listen", "([^"]+)"', COMPOSE)
    assert match, "docker/compose.yaml: no router service"
    return match.group(1)


@pytest.mark.parametrize("name", SCENARIOS)
def test_fleet_file_flies_its_scenario(name: str) -> None:
    path = ROOT / "config" / "fleet" / f"compose_{name}.toml"
    scenario = load_scenario(ROOT / "config" / "scenarios" / f"{name}.toml")
    ids = [v.id for v in scenario.vehicles]
    assert [v["id"] for v in tomllib.loads(path.read_text())["vehicles"]] == ids
    for vehicle in scenario.vehicles:
        config = load_config(path, vehicle.id)
        assert config.fleet.name == name
        assert config.members == sorted(ids)
        assert config.start == vehicle.start and config.target == vehicle.target
        assert config.limits == scenario.limits
        assert config.mission.strategy == scenario.scenario.strategy
        assert config.mission.arrival_radius_m == scenario.scenario.arrival_radius_m
        assert config.mission.wait_for_go
        assert config.control.rate_hz == pytest.approx(1.0 / scenario.scenario.dt_s)
        # The emulator's SITL instance i sends to 14540 + i on the host network.
        assert config.mavlink_url == f"udpin://127.0.0.1:{14540 + vehicle.id}"
        # Every process, the monitor too, connects to the router and listens on loopback (any
        # port) for the peers the router introduces; only the router has a fixed port.
        assert config.zenoh.mode == "peer" and config.zenoh.connect == [_router_endpoint()]
        assert config.zenoh.listen == ["tcp/127.0.0.1:0"]


def test_compose_runs_every_vehicle_once() -> None:
    ids = sorted({v.id for name in SCENARIOS
                  for v in load_scenario(ROOT / "config" / "scenarios" / f"{name}.toml").vehicles})
    companions = re.findall(r'^  companion-(\d+):\n(?:    .*\n)*?    command: \[.*"--vehicle", "(\d+)"\]',
                            COMPOSE, flags=re.MULTILINE)
    assert [(int(a), int(b)) for a, b in companions] == [(i, i) for i in ids]
    # One image: only one service builds, every service runs the same tag.
    assert len(re.findall(r"^ +build:", COMPOSE, flags=re.MULTILINE)) == 1
    assert len(re.findall(r"^ +image:", COMPOSE, flags=re.MULTILINE)) == 1
