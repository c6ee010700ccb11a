"""deploy/fleet.toml, the fleet file README's "On a real airframe" starts from, is valid and
wired as described there: every companion a Zenoh client of its own airframe's router, MAVLink
over a serial port or UDP."""

from __future__ import annotations

from pathlib import Path

from companion.cli import main
from companion.config import load_config

FLEET = Path(__file__).resolve().parents[2] / "deploy" / "fleet.toml"


def test_airframe_fleet_file() -> None:
    assert main(["check", "--config", str(FLEET)]) == 0
    urls = []
    for vehicle in (0, 1, 2):
        config = load_config(FLEET, vehicle)
        assert config.zenoh.mode == "client" and config.zenoh.connect == ["tcp/127.0.0.1:7447"]
        assert config.mission.wait_for_go
        urls.append(config.mavlink_url)
    assert urls == ["serial:///dev/ttyAMA0:921600", "serial:///dev/ttyUSB0:921600",
                    "udpin://0.0.0.0:14540"]
