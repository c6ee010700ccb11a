"""Test your flight code against emulated PX4s, without hardware.

With pytest, name a fixture (the plugin :mod:`sim.testkit.plugin` is registered on install):
``px4_vehicles``, ``zenoh_router``, ``fleet_flight``. Without pytest::

    from sim.testkit import EmulatedFleet

    async with EmulatedFleet(count=3) as fleet:
        await sdk.add_any_connection(fleet[0].mavsdk_url)
        ...

Everything runs on free loopback ports in child processes that stop with the fleet (and by
themselves if this process dies). See README.md, "Testing your flight code".
"""

from .fleet import EmulatedFleet
from .flight import FlightResult, fly_scenario
from .handle import VehicleHandle, VehicleTruth
from .process import ChildError, RequestRefused
from .router import ZenohRouter

__all__ = ["ChildError", "EmulatedFleet", "FlightResult", "RequestRefused", "VehicleHandle",
           "VehicleTruth", "ZenohRouter", "fly_scenario"]
