"""The mission script tested against three emulated PX4s with the pytest plugin.

Run: ``pytest examples/`` (needs ``pip install formation-companion[testing]``).
"""

import asyncio
import math

import pytest
from mission import ARRIVAL_RADIUS_M, WAYPOINTS_NED_M, fly_mission

pytestmark = pytest.mark.asyncio


async def test_three_vehicles_fly_the_mission_and_land(px4_vehicles):
    vehicles = px4_vehicles(count=3)
    results = await asyncio.gather(*(fly_mission(v.mavsdk_url) for v in vehicles))
    for vehicle, result in zip(vehicles, results):
        # Every waypoint reached, as the script saw it over MAVLink...
        assert len(result.reached_m) == len(WAYPOINTS_NED_M)
        assert all(d is not None and d <= ARRIVAL_RADIUS_M for d in result.reached_m), result
        assert result.landed
        # ...and where the emulator knows the vehicle really is: on the ground below the last
        # waypoint, which is relative to the vehicle's own start (PX4's local frame).
        truth = vehicle.truth()
        north, east, _ = WAYPOINTS_NED_M[-1]
        start_n, start_e, _ = vehicle.start_ned_m
        assert truth.landed
        assert math.dist(truth.world_position_ned_m[:2], (start_n + north, start_e + east)) < 1.0
