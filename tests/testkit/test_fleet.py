"""EmulatedFleet and its handles without pytest's plugin: the asyncio API, free ports, the fault
switches reaching the emulator (seen through MAVSDK), refusals, and a dead emulator (~15 s)."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import time
from pathlib import Path

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sim.testkit import ChildError, EmulatedFleet, RequestRefused
from sim.testkit import fleet as fleet_module

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "config" / "scenarios" / "short_keeping.toml"


async def connect(sdk: Mavsdk, url: str) -> object:
    await sdk.add_any_connection(url)
    drone = await sdk.first_autopilot(timeout_s=10.0)
    assert drone is not None, url
    return drone


async def first(stream, condition, timeout_s: float):  # type: ignore[no-untyped-def]
    async def wait():  # type: ignore[no-untyped-def]
        async for item in stream:
            if condition(item):
                return item
    return await asyncio.wait_for(wait(), timeout_s)


def test_bad_settings_are_refused_before_anything_starts() -> None:
    for count in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="count"):
            EmulatedFleet(count=count)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="MIS_TAKEOFF_ALT"):
        EmulatedFleet(params={"MIS_TAKEOFF_ALT": float("nan")})
    with pytest.raises(ValueError, match="places only 5"):
        EmulatedFleet(count=6, scenario=SHORT)


async def test_three_vehicles_their_sysids_starts_and_faults_through_mavsdk() -> None:
    async with EmulatedFleet(count=3) as fleet:
        assert [v.sysid for v in fleet] == [1, 2, 3]
        assert len({v.mavlink_port for v in fleet}) == 3 and len({v.gcs_port for v in fleet}) == 1
        # Without a scenario, PX4's multi-vehicle SITL spacing: 3 m north of each other.
        assert [v.truth().world_position_ned_m for v in fleet] == [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (6.0, 0.0, 0.0)]
        v = fleet[2]
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            drone = await connect(sdk, v.mavsdk_url)
            assert await drone.get_system_id() == 3
            telemetry, param = TelemetryAsync(drone), ParamAsync(drone)

            v.set_param("MIS_TAKEOFF_ALT", 6.5)
            assert v.param("MIS_TAKEOFF_ALT") == 6.5
            assert await param.get_param_float("MIS_TAKEOFF_ALT") == 6.5

            v.low_battery("low")
            battery = await first(telemetry.subscribe_battery(), lambda b: b.remaining_percent < 15.0, 4.0)
            assert battery.remaining_percent > 10.0  # just below BAT_LOW_THR (15 %)
            assert v.truth().battery_warning == 1

            gaps = []
            last = time.monotonic()

            async def watch() -> None:
                nonlocal last
                async for _ in telemetry.subscribe_position_velocity_ned():
                    now = time.monotonic()
                    gaps.append(now - last)
                    last = now

            watcher = asyncio.create_task(watch())
            await asyncio.sleep(0.5)
            v.link_loss(1.0)
            await asyncio.sleep(2.0)
            watcher.cancel()
            assert 0.9 <= max(gaps) <= 1.5, max(gaps)  # silent for the second asked, then back
            assert time.monotonic() - last < 0.2

        v.wind((2.0, -1.0, 0.0), gust_std_mps=0.5)
        v.gps_loss()
        truth = v.truth()  # a fault call returns once the fault is in effect
        assert truth.wind_ned_mps == (2.0, -1.0, 0.0) and not truth.gps_ok
        v.gps_loss(on=False)
        v.reboot()
        deadline = time.monotonic() + 5.0
        while v.truth().boots == 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert v.truth().boots == 2 and v.truth().gps_ok
        assert [u.truth().boots for u in fleet[:2]] == [1, 1]  # the others untouched


def test_refused_faults_name_what_is_wrong_and_the_emulator_keeps_running() -> None:
    with EmulatedFleet(count=1, gcs=False) as fleet:
        v = fleet[0]
        assert v.gcs_port is None and v.gcs_url is None
        for call, match in ((lambda: v.set_param("NOT_A_PARAM", 1.0), "NOT_A_PARAM"),
                            (lambda: v.set_param("MIS_TAKEOFF_ALT", float("inf")), "finite"),
                            (lambda: v.link_loss(-1.0), "duration_s"),
                            (lambda: v.low_battery("flat"), "level"),
                            (lambda: v.wind((1.0, 2.0)), "3 components"),
                            (lambda: v.param("NOPE"), "NOPE")):
            with pytest.raises(RequestRefused, match=match):
                call()
        with pytest.raises(ValueError):  # RequestRefused is a ValueError too
            v.battery(150.0)
        assert v.param("MIS_TAKEOFF_ALT") == 2.5 and v.truth().sysid == 1


def test_a_scenario_places_the_vehicles_below_their_starts() -> None:
    with EmulatedFleet(scenario=SHORT) as fleet:
        assert len(fleet) == 5
        for v, expected in zip(fleet, [(0, 0), (10, 0), (0, 10), (-10, 0), (0, -10)]):
            assert v.start_ned_m == (*map(float, expected), 0.0)
            assert v.truth().world_position_ned_m == v.start_ned_m


def test_a_port_taken_before_the_emulator_binds_it_is_chosen_again(monkeypatch: pytest.MonkeyPatch) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        taken = busy.getsockname()[1]
        real = fleet_module.free_udp_block
        calls = []

        def first_one_busy(count: int) -> int:
            calls.append(count)
            return taken if len(calls) == 1 else real(count)

        monkeypatch.setattr(fleet_module, "free_udp_block", first_one_busy)
        with EmulatedFleet(count=1, gcs=False) as fleet:
            assert fleet[0].truth().sysid == 1
        assert len(calls) == 4  # api_bind (busy), api_remote, then both again


def test_a_dead_emulator_is_reported_with_its_log() -> None:
    with EmulatedFleet(count=1) as fleet:
        os.kill(fleet.pid, signal.SIGKILL)
        time.sleep(0.2)
        with pytest.raises(ChildError, match="not running|exited") as info:
            fleet[0].truth()
        assert not isinstance(info.value, RequestRefused)
