"""MAVSDK's offboard_velocity_ned example flow, unmodified apart from the connection
URL and shorter sleeps, run against the emulator; plus several vehicles at once."""

from __future__ import annotations

import asyncio

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from sim.emulator import Fleet

from .conftest import free_ports

pytestmark = pytest.mark.timeout(60)


async def example_offboard_velocity_ned(system_address: str) -> list[str]:
    """Written the way MAVSDK-Python's examples/offboard_velocity_ned.py is written."""
    log: list[str] = []
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mavsdk:
        await mavsdk.add_any_connection(system_address)
        log.append("Waiting for drone to connect...")
        drone = await mavsdk.first_autopilot(timeout_s=10.0)
        assert drone is not None
        telemetry, action, offboard = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone)

        log.append("Waiting for drone to have a global position estimate...")
        async for health in telemetry.subscribe_health():
            if health.is_global_position_ok and health.is_home_position_ok:
                log.append("-- Global position estimate OK")
                break

        log.append("-- Arming")
        await action.arm()

        log.append("-- Setting initial setpoint")
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))

        log.append("-- Starting offboard")
        try:
            await offboard.start()
        except OffboardError as error:
            log.append(f"Starting offboard mode failed with error code: {error._result.result}")
            log.append("-- Disarming")
            await action.disarm()
            return log

        log.append("-- Go up 2 m/s")
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -2.0, 0.0))
        await asyncio.sleep(2)

        log.append("-- Go North 2 m/s, turn to face East")
        await offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 90.0))
        await asyncio.sleep(2)
        pv = await telemetry.position_velocity_ned()
        log.append(f"north {pv.position.north_m:.1f} down {pv.position.down_m:.1f}")
        assert await telemetry.flight_mode() == FlightMode.OFFBOARD
        assert pv.position.down_m < -2.5 and pv.position.north_m > 1.5  # 2 s at 2 m/s against drag
        heading = (await telemetry.heading()).heading_deg
        log.append(f"heading {heading:.0f}")

        log.append("-- Stopping offboard")
        try:
            await offboard.stop()
        except OffboardError as error:
            log.append(f"Stopping offboard mode failed with error code: {error._result.result}")
        await asyncio.sleep(1.2)
        assert await telemetry.flight_mode() == FlightMode.HOLD
        log.append("-- Landing")
        await action.land()
    return log


async def test_mavsdk_offboard_example_flow() -> None:
    ports = free_ports(1)
    async with Fleet(1, ports) as fleet:
        log = await example_offboard_velocity_ned(f"udpin://0.0.0.0:{ports.api_remote}")
        assert "-- Landing" in log, log
        assert not any("failed" in line for line in log), log
        heading = float(next(line for line in log if line.startswith("heading")).split()[1])
        assert heading == pytest.approx(90.0, abs=15.0)  # yaw setpoint followed at MPC_YAWRAUTO_MAX
        assert fleet.vehicles[0].mode.name == "AUTO_LAND"


async def test_three_vehicles_fly_at_once() -> None:
    ports = free_ports(3)
    starts = [(0.0, 0.0, 0.0), (0.0, 5.0, 0.0), (0.0, 10.0, 0.0)]
    async with Fleet(3, ports, starts_ned_m=starts) as fleet:
        async def fly(i: int) -> float:
            async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
                await sdk.add_any_connection(f"udpin://0.0.0.0:{ports.api_remote + i}")
                drone = await sdk.first_autopilot(timeout_s=10.0)
                assert drone is not None
                telemetry, action, offboard = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone)
                async for ok in telemetry.subscribe_health_all_ok():
                    if ok:
                        break
                await action.arm()
                await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0 - i, 0.0))
                await offboard.start()
                await asyncio.sleep(2.0)
                pv = await telemetry.position_velocity_ned()
                await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
                return pv.velocity.down_m_s

        climbs = await asyncio.gather(*(fly(i) for i in range(3)))
        for i, vz in enumerate(climbs):
            assert vz == pytest.approx(-1.0 - i, abs=0.2)
        for i, v in enumerate(fleet.vehicles):
            assert v.sysid == i + 1 and v.armed
            assert v.world_pos_ned_m[1] == pytest.approx(starts[i][1], abs=0.2)
