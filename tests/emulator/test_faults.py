"""Fault injection (vehicle.faults), each checked through MAVSDK's telemetry: health, battery,
flight mode, position, parameters, connection."""

from __future__ import annotations

import asyncio
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionError, ActionResult
from mavsdk.asyncio.plugins.offboard import VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FixType, FlightMode

from sim.emulator import Fleet

from .conftest import Drone, connect, free_ports, wait_for

pytestmark = pytest.mark.timeout(60)


async def _mode_is(drone: Drone, mode: FlightMode) -> bool:
    return await drone.telemetry.flight_mode() == mode


async def test_gps_loss_health_fix_descend_drift_and_recovery(flying: tuple[Fleet, Drone]) -> None:
    fleet, drone = flying
    v = fleet.vehicles[0]
    await drone.param.set_param_int("EKF2_NOAID_TOUT", 1_000_000)  # dead-reckon 1 s instead of 5
    v.faults.wind((0.0, 5.0, 0.0))
    await asyncio.sleep(1.0)
    t_lost = time.monotonic()
    v.faults.gps_loss()

    async def gps_unhealthy() -> bool:
        health, gps = await drone.telemetry.health(), await drone.telemetry.gps_info()
        return not health.is_global_position_ok and gps.fix_type == FixType.NO_FIX and gps.num_satellites == 0
    assert await wait_for(gps_unhealthy, 1.0, period_s=0.05)
    assert not (await drone.telemetry.health()).is_armable
    # Hold needs a position: once dead-reckoning ends PX4 falls back Return -> Land -> Descend.
    assert await wait_for(lambda: _mode_is(drone, FlightMode.LAND), 3.0, period_s=0.05)
    assert 0.9 < time.monotonic() - t_lost < 2.6
    assert v.failsafe and not v.position_valid()
    # Descend holds no position: the 5 m/s wind carries it east (drag 0.1/s) while it sinks.
    await asyncio.sleep(1.0)
    pv = await drone.telemetry.position_velocity_ned()
    assert 0.3 < pv.velocity.east_m_s < 2.0 and pv.velocity.down_m_s == pytest.approx(0.7, abs=0.15)
    v.faults.gps_loss(False)

    async def recovered() -> bool:
        return (await drone.telemetry.health()).is_global_position_ok and await _mode_is(drone, FlightMode.HOLD)
    assert await wait_for(recovered, 3.0)
    assert not v.failsafe and await drone.telemetry.in_air()


async def test_low_battery_levels_and_com_low_bat_act(flying: tuple[Fleet, Drone]) -> None:
    fleet, drone = flying
    v = fleet.vehicles[0]
    await drone.param.set_param_int("COM_LOW_BAT_ACT", 3)  # Return at critical, Land at emergency
    await drone.param.set_param_float("COM_FAIL_ACT_T", 1.0)
    v.faults.low_battery("low")

    async def battery_below(pct: float) -> bool:
        return (await drone.telemetry.battery()).remaining_percent < pct
    assert await wait_for(lambda: battery_below(15.0), 3.0)  # BATTERY_STATUS comes at 0.5 Hz
    assert (await drone.telemetry.battery()).remaining_percent >= 13.0
    await asyncio.sleep(1.2)
    assert await _mode_is(drone, FlightMode.HOLD) and not v.failsafe  # low only warns
    v.faults.low_battery("critical")
    t0 = time.monotonic()
    assert await wait_for(lambda: _mode_is(drone, FlightMode.RETURN_TO_LAUNCH), 4.0, period_s=0.05)
    assert time.monotonic() - t0 > 0.9  # COM_FAIL_ACT_T: held first
    assert not (await drone.telemetry.health()).is_armable
    v.faults.low_battery("emergency")
    assert await wait_for(lambda: _mode_is(drone, FlightMode.LAND), 4.0)
    assert await wait_for(lambda: battery_below(5.0), 3.0)
    assert v.failsafe


async def test_link_loss_silences_both_ways_and_offboard_falls_back(flying: tuple[Fleet, Drone]) -> None:
    fleet, drone = flying
    v = fleet.vehicles[0]
    await drone.param.set_param_int("COM_OBL_RC_ACT", 5)  # Hold
    await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await drone.offboard.start()
    assert await wait_for(lambda: _mode_is(drone, FlightMode.OFFBOARD), 3.0)
    arrivals: list[float] = []

    async def record() -> None:
        async for _ in drone.telemetry.subscribe_position_velocity_ned():
            arrivals.append(time.monotonic())
    recorder = asyncio.ensure_future(record())
    await asyncio.sleep(0.5)
    v.faults.link_loss(2.5)  # below MAVSDK's 3 s heartbeat timeout, so it keeps streaming
    await asyncio.sleep(2.0)
    assert v.failsafe and v.mode.name == "AUTO_LOITER"  # setpoints stopped arriving: COM_OF_LOSS_T
    assert v.api_link.lost_in > 10  # MAVSDK's setpoints and heartbeats, dropped on arrival
    # Back: telemetry reaches MAVSDK again. (Whether offboard then resumes depends on MAVSDK:
    # on a loaded machine it may time the system out and stop its setpoint stream, so the
    # return to OFFBOARD is not asserted here.)
    await asyncio.sleep(1.5)
    n = len(arrivals)

    async def resumed() -> bool:
        return len(arrivals) > n + 5
    assert await wait_for(resumed, 5.0)
    recorder.cancel()
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:])]
    assert 2.2 < max(gaps) < 3.2  # MAVSDK heard nothing for the 2.5 s


async def test_reboot_as_px4_handles_it_and_parameters_persist() -> None:
    ports = free_ports(1)
    async with Fleet(1, ports) as fleet:
        v = fleet.vehicles[0]
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            drone = await connect(sdk, ports.api_remote)
            assert await wait_for(drone.telemetry.health_all_ok, 10.0)
            await drone.action.arm()
            with pytest.raises(ActionError) as denied:
                await drone.action.reboot()  # Commander: not while armed
            assert denied.value.result == ActionResult.COMMAND_DENIED
            v.faults.reboot()  # the fault handle follows the same rule
            await asyncio.sleep(0.6)
            assert v.boots == 1 and v.armed
            await drone.action.disarm()
            await drone.param.set_param_float("MIS_TAKEOFF_ALT", 4.0)  # as a GCS sets it
            assert v.params["MIS_TAKEOFF_ALT"] == pytest.approx(4.0)
            before_s = v.time_s
            await drone.action.reboot()
            await asyncio.sleep(1.0)
            assert v.boots == 2 and v.api_link.is_down
            assert v.time_s < 0 < before_s  # the boot clock restarts when it comes back

            async def back() -> bool:
                return not v.api_link.is_down
            assert await wait_for(back, 4.0, period_s=0.05)
            assert 0.0 <= v.time_s < 0.5  # booted: time since boot from 0
            await asyncio.sleep(1.2)  # a fresh HEARTBEAT and SYS_STATUS
            assert await wait_for(drone.telemetry.health_all_ok, 4.0)
            assert await _mode_is(drone, FlightMode.HOLD) and not await drone.telemetry.armed()
            assert await drone.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(4.0)  # persisted
            with pytest.raises(ValueError, match="MIS_TAKEOFF_ALT"):
                v.faults.set_param("MIS_TAKEOFF_ALT", float("nan"))
