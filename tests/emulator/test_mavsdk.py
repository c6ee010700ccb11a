"""The emulator flown by MAVSDK (mavsdk>=4, mavsdk.asyncio), an independent client."""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from mavsdk.asyncio.plugins.offboard import AccelerationNed, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState
from pymavlink import mavutil

from sim.emulator import Fleet

from .conftest import Drone, wait_for

pytestmark = pytest.mark.timeout(60)


async def test_takeoff_to_mis_takeoff_alt(flying: tuple[Fleet, Drone]) -> None:
    fleet, drone = flying
    pv = await drone.telemetry.position_velocity_ned()
    assert pv.position.down_m == pytest.approx(-2.5, abs=0.3)
    assert await drone.telemetry.landed_state() == LandedState.IN_AIR
    assert fleet.vehicles[0].armed


async def test_offboard_velocity_tracks(flying: tuple[Fleet, Drone]) -> None:
    fleet, drone = flying
    await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await drone.offboard.start()
    start = await drone.telemetry.position_velocity_ned()
    await drone.offboard.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
    await asyncio.sleep(3.0)
    pv = await drone.telemetry.position_velocity_ned()
    assert await drone.telemetry.flight_mode() == FlightMode.OFFBOARD
    assert pv.velocity.north_m_s == pytest.approx(2.0, abs=0.2)
    assert abs(pv.velocity.east_m_s) < 0.1 and abs(pv.velocity.down_m_s) < 0.1
    advanced = pv.position.north_m - start.position.north_m
    assert 4.0 < advanced < 5.6  # 2 m/s for 3 s minus the ~0.6 s rise, tilt-limited
    assert pv.position.down_m == pytest.approx(start.position.down_m, abs=0.15)


async def test_offboard_acceleration_tracks(flying: tuple[Fleet, Drone]) -> None:
    fleet, drone = flying
    await drone.offboard.set_acceleration_ned(AccelerationNed(0.0, 0.0, 0.0))
    await drone.offboard.start()
    v0 = (await drone.telemetry.position_velocity_ned()).velocity
    await drone.offboard.set_acceleration_ned(AccelerationNed(0.0, 1.0, 0.0))
    t0 = time.monotonic()
    await asyncio.sleep(2.0)
    pv = await drone.telemetry.position_velocity_ned()
    dt = time.monotonic() - t0
    assert await drone.telemetry.flight_mode() == FlightMode.OFFBOARD
    # 1 m/s^2 east for ~2 s through a 0.08 s lag and 0.1/s still-air drag: about 1.8-2.0 m/s
    # (real PX4's SIH quadcopter gained 0.63-0.96 m/s: tests/conformance lists the difference).
    gained = pv.velocity.east_m_s - v0.east_m_s
    assert 0.85 * dt <= gained <= 1.02 * dt, (gained, dt)
    assert abs(pv.velocity.north_m_s) < 0.1
    sp = fleet.vehicles[0].active_setpoint
    assert sp is not None and sp.acc_ned_mps2 == (0.0, 1.0, 0.0)
    assert math.isnan(sp.vel_ned_mps[0])  # MAVSDK's mask 3135: acceleration only


async def test_offboard_loss_failsafe_then_land_and_auto_disarm(flying: tuple[Fleet, Drone]) -> None:
    """A second client streams setpoints, enters OFFBOARD, goes quiet; MAVSDK reports the failsafe."""
    fleet, drone = flying
    v = fleet.vehicles[0]
    await drone.param.set_param_float("COM_FAIL_ACT_T", 1.0)
    await drone.param.set_param_int("COM_OBL_RC_ACT", 4)  # Land
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{v.config.api_bind_port}", source_system=200,
                                      dialect="common")
    try:
        for _ in range(5):
            conn.mav.set_position_target_local_ned_send(0, 1, 1, 1, 2503, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            await asyncio.sleep(0.05)
        conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        for _ in range(10):
            conn.mav.set_position_target_local_ned_send(0, 1, 1, 1, 2503, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            await asyncio.sleep(0.05)
        assert await wait_for(lambda: _mode_is(drone, FlightMode.OFFBOARD), 3.0)
        t_stop = time.monotonic()
        # ...and now silence.
        # Straight to Land, no Hold first, as PX4 SITL does on offboard loss.
        assert await wait_for(lambda: _mode_is(drone, FlightMode.LAND), 3.0)
        t_land = time.monotonic() - t_stop
        assert 0.9 <= t_land <= 2.6  # COM_OF_LOSS_T 1 s + heartbeat period
        assert v.failsafe
        assert await wait_for(lambda: _not(drone.telemetry.armed), 15.0)
        pv = await drone.telemetry.position_velocity_ned()
        assert abs(pv.position.down_m) < 0.05
        assert await drone.telemetry.landed_state() == LandedState.ON_GROUND
    finally:
        conn.close()


async def _mode_is(drone: Drone, mode: FlightMode) -> bool:
    return await drone.telemetry.flight_mode() == mode


async def _not(getter: object) -> bool:
    return not await getter()  # type: ignore[operator]


async def test_land_and_auto_disarm(flying: tuple[Fleet, Drone]) -> None:
    fleet, drone = flying
    await drone.action.land()
    assert await wait_for(lambda: _mode_is(drone, FlightMode.LAND), 3.0)
    t0 = time.monotonic()
    assert await wait_for(lambda: _not(drone.telemetry.armed), 12.0)
    # 2.5 m at 0.7 m/s is ~3.6 s, plus land detection and COM_DISARM_LAND 2 s.
    assert 4.5 < time.monotonic() - t0 < 9.0
    assert fleet.vehicles[0].body.on_ground
