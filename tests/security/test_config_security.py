"""The fleet file's [zenoh] security settings: secured unless explicitly insecure, TLS-only
endpoints, credential paths relative to the file, the monitor's credentials at the top."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import pytest

from companion import pki
from companion.bus import zenoh_config
from companion.config import ConfigError, ZenohSettings, load_config, load_fleet_zenoh

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"


def _fleet(tmp_path: Path, zenoh: str) -> Path:
    path = tmp_path / "fleet.toml"
    path.write_text(f'[fleet]\nname = "f"\n[zenoh]\n{zenoh}\n'
                    '[[vehicles]]\nid = 0\ntarget = [1.0, 0.0, -5.0]\n'
                    '[vehicles.zenoh]\ntls_certificate = "pki/vehicle-0.pem"\n'
                    'tls_private_key = "pki/vehicle-0.key"\n')
    return path


def test_no_credentials_and_not_insecure_is_refused_naming_the_key(tmp_path: Path) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text('[fleet]\nname = "f"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n'
                    '[[vehicles]]\nid = 0\ntarget = [1.0, 0.0, -5.0]\n')
    with pytest.raises(ConfigError) as err:
        load_config(path, 0)
    assert "insecure = true - at `$.zenoh.tls_ca`" in str(err.value)
    assert "expected tls/HOST:PORT, got 'tcp/127.0.0.1:7447' - at `$.zenoh.connect`" in str(err.value)
    with pytest.raises(ConfigError, match="no credentials"):
        zenoh_config(ZenohSettings())  # code that opens a bus must choose too


def test_insecure_with_credentials_is_contradictory(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="choose one - at `\\$.zenoh.insecure`"):
        load_config(_fleet(tmp_path, 'insecure = true\ntls_ca = "pki/ca.pem"'), 0)


def test_paths_are_relative_to_the_file_and_the_top_level_is_the_monitors(tmp_path: Path) -> None:
    path = _fleet(tmp_path, 'connect = ["tls/127.0.0.1:7447"]\ntls_ca = "pki/ca.pem"\n'
                            'tls_certificate = "pki/monitor.pem"\ntls_private_key = "pki/monitor.key"')
    vehicle = load_config(path, 0).zenoh
    assert vehicle.tls_ca == str(tmp_path / "pki" / "ca.pem")
    assert vehicle.tls_certificate == str(tmp_path / "pki" / "vehicle-0.pem")
    assert load_fleet_zenoh(path).tls_certificate == str(tmp_path / "pki" / "monitor.pem")


def test_missing_credential_files_name_the_key_and_the_command(tmp_path: Path) -> None:
    path = _fleet(tmp_path, 'connect = ["tls/127.0.0.1:7447"]\ntls_ca = "pki/ca.pem"')
    with pytest.raises(ConfigError, match="companion pki init.*at `\\$.zenoh.tls_ca`"):
        zenoh_config(load_config(path, 0).zenoh, fleet="f", members=[0])
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--config", str(path),
                           "--vehicle", "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "$.zenoh.tls_ca" in proc.stderr


def test_insecure_warns_at_start(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="companion.security"):
        zenoh_config(ZenohSettings(insecure=True), fleet="f")
    assert [r.getMessage() for r in caplog.records] == ["insecure_bus"]


def test_the_example_fleet_file_is_secured() -> None:
    z = load_config(EXAMPLE, 1).zenoh
    assert not z.insecure and z.tls_certificate.endswith("pki/vehicle-1.pem")
    assert all(e.startswith("tls/") for e in z.connect)


def test_pki_cli_makes_an_authority_and_refuses_an_unknown_role(tmp_path: Path) -> None:
    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "companion.cli", "pki", *args],
                              capture_output=True, text=True, timeout=60)
    assert cli("issue", "mission", "--dir", str(tmp_path)).returncode == 2  # no authority yet
    assert cli("init", "--dir", str(tmp_path), "--fleet", "f").returncode == 0
    assert cli("init", "--dir", str(tmp_path), "--fleet", "f").returncode == 2  # never replaced
    assert cli("issue", "vehicle-7", "--dir", str(tmp_path), "--host", "10.0.0.7").returncode == 0
    assert pki.role_of(tmp_path / "vehicle-7.pem") == "vehicle-7"
    assert (tmp_path / "vehicle-7.key").stat().st_mode & 0o077 == 0
    bad = cli("issue", "pilot", "--dir", str(tmp_path))
    assert bad.returncode == 2 and "unknown role 'pilot'" in bad.stderr


@pytest.mark.parametrize(("options", "says"), [
    ({"connect": "tls/127.0.0.1:7447"}, "give --pki DIR"),
    ({"connect": "tcp/127.0.0.1:7447", "pki": Path("pki")}, "connects to a tls/ endpoint"),
    ({"pki": Path("pki")}, "it goes with --connect"),
    ({"connect": "tls/127.0.0.1:7447", "insecure": True}, "an --insecure one to a tcp/"),
])
def test_joining_an_airspace_needs_its_authority(options: dict[str, object], says: str) -> None:
    from sim.runner import RunOptions

    with pytest.raises(ConfigError, match=says.replace("/", ".")):
        RunOptions(**options).check()  # type: ignore[arg-type]
    RunOptions(connect="tls/127.0.0.1:7447", pki=Path("pki")).check()
    RunOptions(connect="tcp/127.0.0.1:7447", insecure=True).check()


def test_an_airspace_credential_is_issued_by_its_authority_without_its_key(tmp_path: Path) -> None:
    pki.init_ca(tmp_path / "airspace", "airspace", days=1.0)
    c = pki.issue(tmp_path / "airspace", "vehicle-0", days=1.0, into=tmp_path / "out")
    assert c.certificate_pem.parent == tmp_path / "out" and c.role == "vehicle-0"
    assert c.ca_pem.read_bytes() == (tmp_path / "airspace" / pki.CA_CERT).read_bytes()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "ca.pem", "vehicle-0.key", "vehicle-0.pem"]


def test_joining_with_a_folder_that_holds_no_authority_says_what_to_run(tmp_path: Path) -> None:
    from companion.scenario import load_scenario
    from sim.runner import LiveRun, RunOptions

    scenario = load_scenario(EXAMPLE.parents[1] / "scenarios" / "airspace" / "north.toml")
    run = LiveRun(scenario, tmp_path / "out", RunOptions(connect="tls/127.0.0.1:7447",
                                                          pki=tmp_path))
    with pytest.raises(ConfigError, match="companion pki init --dir"):
        run.make_credentials()
