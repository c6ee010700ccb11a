"""A fault test: the GPS drops out while your code flies in offboard. What does it see?

PX4 (and the emulated PX4, which follows PX4's source here) reports the receiver's loss at
once (GPS_RAW_INT fix type NO_FIX, the GPS health bit down), keeps flying offboard while EKF2
dead-reckons (EKF2_NOAID_TOUT, 5 s by default: 1 s here to keep the test short), then has no
position: it leaves offboard for Land (Descend, without a position) and says so in a
STATUSTEXT. Your code should notice each of these, not only the last.

Run: ``pytest examples/`` (needs ``pip install formation-companion[testing]``).
"""

import asyncio

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FixType, FlightMode, TelemetryAsync

pytestmark = pytest.mark.asyncio

DEAD_RECKONING_S = 1.0


async def first(stream, condition, timeout_s):
    """The first item of a MAVSDK stream that meets condition (TimeoutError if none)."""
    async def wait():
        async for item in stream:
            if condition(item):
                return item
    return await asyncio.wait_for(wait(), timeout_s)


async def test_gps_loss_mid_offboard(px4_vehicles):
    (vehicle,) = px4_vehicles(count=1, params={"EKF2_NOAID_TOUT": DEAD_RECKONING_S * 1e6})
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(vehicle.mavsdk_url)
        drone = await sdk.first_autopilot(timeout_s=10.0)
        telemetry, action, offboard = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone)
        await first(telemetry.subscribe_health_all_ok(), bool, 10.0)

        # The user's code: climb in offboard and hover at about 3 m.
        await action.arm()
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.5, 0.0))
        await offboard.start()
        await first(telemetry.subscribe_position_velocity_ned(), lambda pv: pv.position.down_m < -3.0, 10.0)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        texts = []
        collect = asyncio.create_task(first(telemetry.subscribe_status_text(),
                                            lambda t: texts.append(t.text) or False, 60.0))

        vehicle.gps_loss()

        # 1. At once: the receiver has no fix and the GPS is reported unhealthy...
        await first(telemetry.subscribe_gps_info(), lambda g: g.fix_type == FixType.NO_FIX, 1.0)
        await first(telemetry.subscribe_health(), lambda h: not h.is_global_position_ok, 1.0)
        # ...but the vehicle still flies offboard on EKF2's dead-reckoning.
        assert await telemetry.flight_mode() == FlightMode.OFFBOARD
        assert vehicle.truth().position_valid

        # 2. When EKF2 gives up, PX4 has no position: offboard cannot run, it lands.
        await first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND, DEAD_RECKONING_S + 2.0)
        assert any("no valid position" in t for t in texts), texts
        descending = await first(telemetry.subscribe_position_velocity_ned(),
                                 lambda pv: pv.velocity.down_m_s > 0.5, 3.0)
        assert descending.velocity.down_m_s < 1.0  # MPC_LAND_SPEED, 0.7 m/s
        assert not await offboard.is_active()  # MAVSDK stopped streaming our setpoints
        truth = vehicle.truth()
        assert truth.failsafe and not truth.gps_ok and not truth.position_valid
        collect.cancel()
