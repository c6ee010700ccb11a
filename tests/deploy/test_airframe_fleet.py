"""deploy/fleet.toml, the fleet file README's "On a real airframe" starts from, is valid and
wired as described there: every companion a Zenoh client of its own airframe's router over
mutual TLS with its own vehicle's credentials, MAVLink over a serial port or UDP."""

from __future__ import annotations

from pathlib import Path

from companion.cli import main
from companion.config import load_config

FLEET = Path(__file__).resolve().parents[2] / "deploy" / "fleet.toml"
PKI = "/etc/formation-companion/pki"  # each airframe's credentials (README "Security")


def test_airframe_fleet_file() -> None:
    assert main(["check", "--config", str(FLEET)]) == 0
    urls = []
    for vehicle in (0, 1, 2):
        config = load_config(FLEET, vehicle)
        assert config.zenoh.mode == "client" and config.zenoh.connect == ["tls/127.0.0.1:7447"]
        assert not config.zenoh.insecure and config.zenoh.tls_ca == f"{PKI}/ca.pem"
        assert (config.zenoh.tls_certificate, config.zenoh.tls_private_key) == (
            f"{PKI}/vehicle-{vehicle}.pem", f"{PKI}/vehicle-{vehicle}.key")
        assert config.mission.wait_for_go
        urls.append(config.mavlink_url)
    assert urls == ["serial:///dev/ttyAMA0:921600", "serial:///dev/ttyUSB0:921600",
                    "udpin://0.0.0.0:14540"]
