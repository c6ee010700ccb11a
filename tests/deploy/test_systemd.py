"""The systemd units in deploy/systemd/: ``systemd-analyze verify`` accepts them without a
single warning (it only warns, exit 0, on unknown keys or bad values, so its output must be
empty), and they say what the airframe needs: one instance per vehicle, SIGTERM to stop
(offboard stop), restart on failure with a start limit and none after a bad config, journald.

The shipped paths (/opt/formation-companion/bin) are replaced by this venv's, because verify
also checks that the commands exist and are executable.
"""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNITS = Path(__file__).resolve().parents[2] / "deploy" / "systemd"
PREFIX = "/opt/formation-companion/bin"

pytestmark = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                reason="systemd-analyze is not installed (Debian: systemd)")


def _installed(tmp_path: Path, text_by_name: dict[str, str]) -> Path:
    for name, text in text_by_name.items():
        (tmp_path / name).write_text(text.replace(PREFIX, str(Path(sys.executable).parent)))
    return tmp_path


def _verify(units: list[Path]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["systemd-analyze", "verify", *map(str, units)], capture_output=True,
                          text=True, timeout=60)


def _shipped() -> dict[str, str]:
    return {p.name: p.read_text() for p in UNITS.glob("*.service")}


def test_units_verify_cleanly(tmp_path: Path) -> None:
    assert sorted(_shipped()) == ["companion@.service", "formation-router.service"]
    root = _installed(tmp_path, _shipped())
    result = _verify([root / "companion@0.service", root / "companion@3.service",
                      root / "formation-router.service"])
    assert result.returncode == 0, result.stderr
    assert result.stdout + result.stderr == ""


def test_verify_catches_a_bad_key(tmp_path: Path) -> None:
    """The check above can fail: a misspelt key is reported."""
    text = _shipped()["companion@.service"].replace("KillSignal=", "KilSignal=")
    root = _installed(tmp_path, {"companion@.service": text})
    result = _verify([root / "companion@1.service"])
    assert "Unknown key 'KilSignal'" in result.stderr


def _service(name: str) -> configparser.SectionProxy:
    parser = configparser.ConfigParser(strict=False, interpolation=None, delimiters=("=",))
    parser.optionxform = str  # type: ignore[assignment, method-assign]
    parser.read_string(_shipped()[name])
    return parser


def test_companion_unit_settings() -> None:
    unit = _service("companion@.service")
    service = unit["Service"]
    assert service["ExecStart"].endswith("companion run --config ${FLEET_FILE} --vehicle %i")
    assert "companion check" in service["ExecStartPre"]
    assert service["KillSignal"] == "SIGTERM" and service["KillMode"] == "mixed"
    assert service["Restart"] == "on-failure" and service["RestartPreventExitStatus"] == "2"
    assert int(unit["Unit"]["StartLimitBurst"]) >= 1 and int(unit["Unit"]["StartLimitIntervalSec"]) > 0
    assert service["StandardError"] == "journal" and service["StandardOutput"] == "journal"
    assert "dialout" in service["SupplementaryGroups"]
