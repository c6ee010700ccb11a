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


def test_a_certificate_carries_its_fleet_and_an_airspace_issues_for_each_fleet(
        tmp_path: Path) -> None:
    pki.init_ca(tmp_path / "airspace", "airspace", days=1.0)
    own = pki.issue(tmp_path / "airspace", "router", days=1.0)
    north = pki.issue(tmp_path / "airspace", "vehicle-3", days=1.0, fleet="north",
                      into=tmp_path / "north")
    assert (pki.role_of(own.certificate_pem), pki.fleet_of(own.certificate_pem)) == \
        ("router", "airspace")
    assert (north.role, pki.fleet_of(north.certificate_pem)) == ("vehicle-3", "north")
    assert pki.authority_of(north.ca_pem) == "airspace"
    with pytest.raises(pki.PkiError, match="not a fleet name"):
        pki.issue(tmp_path / "airspace", "vehicle-3", fleet="no/slash")


def test_the_access_control_binds_each_role_to_its_certificates_fleet() -> None:
    from companion.security import acl

    def puts(config: dict) -> dict[str, list[str]]:
        """CN -> key expressions it may put (or declare a token on)."""
        rules = {r["id"]: r for r in config["rules"]}
        names = {s["id"]: s["cert_common_names"] for s in config["subjects"]}
        out: dict[str, list[str]] = {}
        for p in config["policies"]:
            for rule in (rules[r] for r in p["rules"]):
                publishes = {"put", "liveliness_token"} & set(rule["messages"])
                if rule["flows"] == ["ingress"] and publishes:
                    for cn in (cn for s in p["subjects"] for cn in names[s]):
                        out.setdefault(cn, []).extend(rule["key_exprs"])
        return out

    own = puts(acl("sec", [0, 1], authority="sec"))
    # its own keys, the ADS-B traffic it hears, its token
    assert own["vehicle-1@sec"] == ["fleet/sec/vehicles/1/*", "fleet/sec/obstacles/adsb-$*",
                                    "fleet/sec/alive/1"]
    assert own["replay@sec"] == ["fleet/replay-$*/**"]  # never the fleet's, nor another's
    assert own["router@sec"] == ["fleet/**"]
    assert "monitor@sec" not in own and not [cn for cn in own if not cn.endswith("@sec")]
    shared = puts(acl("north", [0], airspace=True, admit=["south"], authority="airspace"))
    assert shared["vehicle-3@south"] == ["fleet/south/vehicles/3/*",
                                         "fleet/south/obstacles/adsb-$*", "fleet/south/alive/3"]
    assert shared["mission@south"] == ["fleet/south/mission", "fleet/south/command"]
    assert "vehicle-3@north" not in shared  # north's own ids are its fleet file's: 0 only
    assert shared["router@airspace"] == ["fleet/**"]
    assert {cn.split("@")[1] for cn in shared} == {"north", "south", "airspace"}
    # not in an airspace, an admitted fleet cannot publish to this bus anyway
    assert not [cn for cn in puts(acl("north", [0], admit=["south"])) if "south" in cn]


def test_a_fleet_file_admits_fleets_but_never_a_replays_name(tmp_path: Path) -> None:
    base = ('[fleet]\nname = "north"\n{admit}[zenoh]\ninsecure = true\n'
            '[[vehicles]]\nid = 0\ntarget = [10.0, 0.0, -10.0]\n')
    path = tmp_path / "fleet.toml"
    path.write_text(base.format(admit='admit = ["south"]\n'))
    assert load_config(path, 0).fleet.admit == ["south"]
    path.write_text(base.format(admit='admit = ["south", "replay-north"]\n'))
    with pytest.raises(ConfigError, match=r"'replay-north'.*replay's.*\$\.fleet\.admit\[1\]"):
        load_config(path, 0)
    path.write_text(base.format(admit="").replace('"north"', '"replay-x"'))
    with pytest.raises(ConfigError, match=r"\$\.fleet\.name"):
        load_config(path, 0)
    from sim.runner import RunOptions

    with pytest.raises(ConfigError, match="a replay's name"):
        RunOptions(admit=["replay-north"]).check()


def test_a_flights_own_authority_key_is_not_left_in_its_output(tmp_path: Path) -> None:
    from companion.scenario import load_scenario
    from sim.runner import LiveRun, RunOptions

    scenario = load_scenario(EXAMPLE.parents[1] / "scenarios" / "airspace" / "north.toml")
    run = LiveRun(scenario, tmp_path / "out", RunOptions())
    run.make_credentials()
    names = sorted(p.name for p in run.pki_dir.iterdir())
    assert pki.CA_KEY not in names and "ca.pem" in names and "vehicle-1.key" in names
    assert pki.fleet_of(run.pki_dir / "vehicle-1.pem") == "north"
    assert pki.fleet_of(run.pki_dir / "replay.pem") == "north"
