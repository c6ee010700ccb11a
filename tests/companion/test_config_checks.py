"""What `companion check` and the scenario loader refuse or warn about, each naming the key:
a start or target below the floor, a fleet of no vehicles, a mavlink_url MAVSDK would not
take (or that smuggles a shell command), a secured bus listening beyond loopback."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from companion.bus import zenoh_config
from companion.cli import main
from companion.config import ConfigError, ZenohSettings, listen_warnings, load_config, mavlink_url_problem
from companion.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "config" / "fleet" / "example.toml"
SHORT = ROOT / "config" / "scenarios" / "short_keeping.toml"


def _edited(tmp_path: Path, source: Path, old: str, new: str, name: str = "") -> Path:
    text = source.read_text()
    assert old in text
    path = tmp_path / (name or source.name)
    path.write_text(text.replace(old, new, 1))
    return path


def test_a_scenario_target_or_start_below_the_floor_is_refused_naming_the_key(tmp_path):
    target = _edited(tmp_path, SHORT, "target = [120.0, 0.0, -10.0]", "target = [120.0, 0.0, -1.0]")
    with pytest.raises(ScenarioError, match=r"\$\.vehicles\[0\]\.target: .*below the floor "
                                            r"min_altitude_m = 2 m"):
        load_scenario(target)
    start = _edited(tmp_path, SHORT, "start = [10.0, 0.0, -10.0]", "start = [10.0, 0.0, 3.0]",
                    "start.toml")
    with pytest.raises(ScenarioError, match=r"\$\.vehicles\[1\]\.start: .*below the floor"):
        load_scenario(start)
    # The floor is the scenario's: with none, or a lower one, the same point is fine.
    no_floor = tmp_path / "no_floor.toml"
    no_floor.write_text(target.read_text().replace("d_th_m = 4.0", "d_th_m = 4.0\nmin_altitude_m = 0.5"))
    assert load_scenario(no_floor).vehicles[0].target[2] == -1.0


def test_a_fleet_target_below_the_floor_is_refused_naming_the_key(tmp_path):
    path = _edited(tmp_path, EXAMPLE, "target = [100.0, 0.0, -10.0]", "target = [100.0, 0.0, 0.0]")
    with pytest.raises(ConfigError, match=r"\(vehicle 0\): target .* below the floor .* at `\$\.target`"):
        load_config(path, 0)
    assert main(["check", "--config", str(path)]) == 2


def test_a_fleet_of_no_vehicles_is_refused_naming_the_key(tmp_path, capsys):
    text = EXAMPLE.read_text()
    path = tmp_path / "empty.toml"
    path.write_text(text[:text.index("\n[[vehicles]]")].replace("\n[fleet]\n", "\nvehicles = []\n[fleet]\n", 1))
    assert main(["check", "--config", str(path)]) == 2
    assert "at least one [[vehicles]] entry" in capsys.readouterr().err
    assert "`$.vehicles`" in str(pytest.raises(ConfigError, load_config, path, 0).value)


@pytest.mark.parametrize("url", ["udpin://0.0.0.0:14540", "udpout://192.168.1.20:14550",
                                 "tcpin://0.0.0.0:5760", "tcpout://px4.local:5760",
                                 "udpin://[::1]:14540", "serial:///dev/ttyAMA0:921600",
                                 "serial:///dev/ttyUSB0", "serial_flowcontrol:///dev/ttyS1:57600"])
def test_mavsdk_connection_strings_pass(url):
    assert mavlink_url_problem(url) is None


@pytest.mark.parametrize("url", ["udpin://;rm -rf /:1", "udpin://0.0.0.0", "udpin://0.0.0.0:0",
                                 "udpin://0.0.0.0:65536", "udpin://300.1.1.1:14540",
                                 "udp://0.0.0.0:14540", "http://x:80", "0.0.0.0:14540",
                                 "serial://ttyUSB0:57600", "serial:///dev/ttyUSB0:fast",
                                 "udpin://$(reboot):14540"])
def test_other_mavlink_urls_are_refused_naming_the_forms(tmp_path, url, capsys):
    path = _edited(tmp_path, EXAMPLE, '# mavlink_url = "udpin://0.0.0.0:14540"',
                   f"mavlink_url = {json.dumps(url)}")
    assert main(["check", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert "at `$.mavlink_url`" in err and "udpin://HOST:PORT" in err and "serial://DEVICE" in err


def _secured(listen: list[str]) -> ZenohSettings:
    return ZenohSettings(listen=listen, tls_ca="ca.pem", tls_certificate="c.pem", tls_private_key="c.key")


def test_a_secured_listen_beyond_loopback_is_warned_about():
    assert listen_warnings(_secured(["tls/127.0.0.1:7447", "tls/[::1]:7448", "tls/localhost:7449"])) == []
    for endpoint in ("tls/0.0.0.0:7447", "tls/[::]:7447", "tls/192.168.1.5:7447"):
        (warning,) = listen_warnings(_secured([endpoint]))
        assert endpoint in warning and "$.zenoh.listen" in warning


def test_companion_check_and_start_warn_on_a_network_listen(tmp_path):
    path = _edited(tmp_path, EXAMPLE, "listen = []", 'listen = ["tls/0.0.0.0:7450"]')
    check = subprocess.run([sys.executable, "-m", "companion.cli", "check", "--config", str(path)],
                           capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stderr
    assert "warning" in check.stderr and "tls/0.0.0.0:7450" in check.stderr, check.stderr
    assert "1 warnings" in check.stdout
    # At start: every session opened with such settings logs it (the daemon's, the monitor's).
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append  # type: ignore[method-assign]
    logging.getLogger("companion.bus").addHandler(handler)
    try:
        zenoh_config(ZenohSettings(listen=["tcp/0.0.0.0:7450"], insecure=True))
        assert not records  # an insecure bus is warned about as a whole (insecure_bus)
        try:
            zenoh_config(_secured(["tls/0.0.0.0:7450"]))
        except ConfigError:
            pass  # the credentials do not exist: the warning came first
    finally:
        logging.getLogger("companion.bus").removeHandler(handler)
    assert [r.getMessage() for r in records] == ["listen_not_loopback"]
