"""The testkit's px4-sitl backend: argument checks and refusals without PX4, and a real fleet
of two PX4 SITL instances (heartbeats as their sysids, spawned 3 m apart as the emulator
places them, truth and faults refused). The real part is skipped only without PX4 SITL."""

from __future__ import annotations

import math
import stat
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from sim.emulator import NoiseConfig, WindConfig
from sim.emulator.geo import PX4_SITL_HOME, LocalProjection
from sim.px4sitl import PX4_SITL_ENV, Px4Instance, Px4SitlError
from sim.testkit import EmulatedFleet, EmulatorOnly, Px4VehicleHandle

ROOT = Path(__file__).resolve().parents[2]


def test_unknown_backend_and_emulator_only_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="backend must be one of emulator, px4-sitl"):
        EmulatedFleet(1, backend="gazebo")
    for settings in ({"wind": WindConfig()}, {"noise": NoiseConfig()}, {"seed": 3}):
        with pytest.raises(ValueError, match="wind, noise and seed are the emulator's"):
            EmulatedFleet(1, backend="px4-sitl", **settings)  # type: ignore[arg-type]


def test_missing_px4_says_how_to_get_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(PX4_SITL_ENV, raising=False)
    with pytest.raises(Px4SitlError, match="make px4_sitl_default"):
        EmulatedFleet(1, backend="px4-sitl")
    with pytest.raises(Px4SitlError, match="no run-sih.sh"):
        EmulatedFleet(1, backend="px4-sitl", px4_sitl_dir=tmp_path)


def _fake_sitl(root: Path) -> Path:
    (root / "bin").mkdir(parents=True)
    for rel in ("run-sih.sh", "bin/px4"):
        (root / rel).write_text("#!/bin/sh\nexit 0\n")
        (root / rel).chmod((root / rel).stat().st_mode | stat.S_IXUSR)
    return root


CALLS: list[tuple[str, dict[str, Any]]] = [
    ("truth", {}), ("param", {"name": "COM_OF_LOSS_T"}), ("link_loss", {"duration_s": 1.0}),
    ("gps_loss", {}), ("battery", {"remaining_pct": 50.0}), ("low_battery", {}), ("wind", {}),
    ("set_param", {"name": "COM_OF_LOSS_T", "value": 1.0}), ("reboot", {})]


@pytest.mark.parametrize("call, args", CALLS, ids=[c for c, _ in CALLS])
def test_emulator_only_calls_raise_on_px4(tmp_path: Path, call: str, args: dict[str, Any]) -> None:
    handle = Px4VehicleHandle(Px4Instance(_fake_sitl(tmp_path / "sitl"), 4, tmp_path / "w"),
                              (0.0, 0.0, 0.0))
    assert (handle.sysid, handle.mavsdk_url) == (5, "udpin://0.0.0.0:14544")
    with pytest.raises(EmulatorOnly, match=rf"^{call}\(\): only the emulator backend has this.*"
                                           r"instance 4.*MAVSDK"):
        getattr(handle, call)(**args)


@pytest.mark.px4
@pytest.mark.timeout(180)
def test_two_real_px4s_heartbeat_and_spawn_3_m_apart(px4_sitl_dir: Path, px4_vehicles) -> None:
    fleet = px4_vehicles(2, backend="px4-sitl", px4_sitl_dir=px4_sitl_dir)
    assert all(isinstance(v, Px4VehicleHandle) for v in fleet)
    assert [v.sysid for v in fleet] == [v.instance + 1 for v in fleet]
    fixes = []
    for v in fleet:
        link = mavutil.mavlink_connection(v.pymavlink_url, source_system=250)
        try:
            hb = link.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
            assert hb is not None and hb.get_srcSystem() == v.sysid
            fix = link.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=10)
            assert fix is not None
            fixes.append(LocalProjection(PX4_SITL_HOME).to_local(fix.lat * 1e-7, fix.lon * 1e-7))
        finally:
            link.close()
        with pytest.raises(EmulatorOnly):
            v.truth()
    # vehicle i stands SITL_SPACING_M = 3 m north of i-1; EKF2's GPS fix spread here ~0.5 m
    (n0, e0), (n1, e1) = fixes
    assert math.hypot(n0 - 0.0, e0) < 1.0 and math.hypot(n1 - 3.0, e1) < 1.0, fixes
