"""A mission script of the kind you test against emulated PX4s: the "flight code" under test.

Each vehicle arms, climbs and flies a square leg in offboard position control (local NED,
relative to where it stands), then lands. Run it against three emulated PX4s::

    python examples/mission.py                      # starts EmulatedFleet(count=3) itself
    python examples/mission.py --url udpin://0.0.0.0:14540 --url udpin://0.0.0.0:14541

The second form flies whatever listens there: PX4 SITL, ``fleet-sim vehicles``, a real vehicle.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time
from dataclasses import dataclass

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import LandedState, TelemetryAsync

#: The mission, local NED metres from the vehicle's own start: up 3 m, 6 m north, 6 m east.
WAYPOINTS_NED_M = [(0.0, 0.0, -3.0), (6.0, 0.0, -3.0), (6.0, 6.0, -3.0)]
#: A waypoint counts as reached this near (m).
ARRIVAL_RADIUS_M = 0.5


@dataclass
class MissionResult:
    """What one vehicle did: the distance to each waypoint when it was reached, and whether it
    landed (None for a waypoint not reached within the timeout)."""

    url: str
    reached_m: list[float | None]
    landed: bool


async def _distance_when_near(telemetry: TelemetryAsync, target: tuple[float, float, float],
                              timeout_s: float) -> float | None:
    deadline = time.monotonic() + timeout_s
    async for pv in telemetry.subscribe_position_velocity_ned():
        p = pv.position
        distance = math.dist((p.north_m, p.east_m, p.down_m), target)
        if distance <= ARRIVAL_RADIUS_M:
            return distance
        if time.monotonic() > deadline:
            return None
    return None


async def _landed(telemetry: TelemetryAsync, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    async for state in telemetry.subscribe_landed_state():
        if state == LandedState.ON_GROUND:
            return True
        if time.monotonic() > deadline:
            return False
    return False


async def fly_mission(url: str, waypoints: list[tuple[float, float, float]] = WAYPOINTS_NED_M,
                      leg_timeout_s: float = 20.0) -> MissionResult:
    """Connect to the PX4 at url, fly the waypoints in offboard, land."""
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(url)
        drone = await sdk.first_autopilot(timeout_s=10.0)
        if drone is None:
            raise RuntimeError(f"no autopilot answered on {url}")
        telemetry, action, offboard = TelemetryAsync(drone), ActionAsync(drone), OffboardAsync(drone)
        async for ok in telemetry.subscribe_health_all_ok():
            if ok:
                break
        here = (await telemetry.position_velocity_ned()).position
        await action.arm()
        await offboard.set_position_ned(PositionNedYaw(here.north_m, here.east_m, here.down_m, 0.0))
        await offboard.start()
        reached: list[float | None] = []
        for waypoint in waypoints:
            await offboard.set_position_ned(PositionNedYaw(*waypoint, 0.0))
            reached.append(await _distance_when_near(telemetry, waypoint, leg_timeout_s))
        await action.land()
        return MissionResult(url, reached, await _landed(telemetry, leg_timeout_s))


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--url", action="append", help="MAVSDK connection URL (repeat per vehicle); "
                        "default: three emulated PX4s")
    args = parser.parse_args()
    if args.url:
        results = await asyncio.gather(*(fly_mission(url) for url in args.url))
    else:
        from sim.testkit import EmulatedFleet

        async with EmulatedFleet(count=3) as fleet:
            results = await asyncio.gather(*(fly_mission(v.mavsdk_url) for v in fleet))
    for r in results:
        print(f"{r.url}: waypoints reached at {r.reached_m} m, landed: {r.landed}")


if __name__ == "__main__":
    asyncio.run(main())
