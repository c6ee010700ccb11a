"""Test your flight code against emulated PX4s, without hardware.

With pytest, name a fixture (the plugin :mod:`sim.testkit.plugin` is registered on install):
``px4_vehicles``, ``zenoh_router``, ``fleet_flight``. Without pytest::

    from sim.testkit import EmulatedFleet

    async with EmulatedFleet(count=3) as fleet:
        await sdk.add_any_connection(fleet[0].mavsdk_url)
        ...

Everything runs on free loopback ports in child processes that stop with the fleet (and by
themselves if this process dies). See README.md, "Testing your flight code".

The same tests run against real PX4 SITL (PX4's ``px4`` with its SIH quadcopter, e.g.
``../shared/px4-sitl``): ``EmulatedFleet(count=3, backend="px4-sitl", px4_sitl_dir=DIR)``
(or ``$PX4_SITL_DIR``), the fixture's ``px4_vehicles(3, backend="px4-sitl")``, and
``fleet_flight(scenario, px4_sitl=DIR)``. Real PX4 runs on PX4's fixed ports (the first free
instances i: sysid i + 1, ``udpin://0.0.0.0:14540+i``), takes 5-10 s to be ready and about a
fifth of a core each while idle. What only the emulator has, its handles refuse with
:class:`EmulatorOnly` rather than ignore: ``truth()``, ``param()`` and every fault switch
(use MAVSDK's telemetry and param plugins instead); ``kill()`` crashes that PX4. Wind, noise
and seeds are the emulator's (ValueError on PX4).
"""

from .fleet import EmulatedFleet
from .flight import FlightResult, fly_scenario
from .handle import VehicleHandle, VehicleTruth
from .process import ChildError, RequestRefused
from .px4_backend import EmulatorOnly, Px4VehicleHandle
from .router import ZenohRouter

__all__ = ["ChildError", "EmulatedFleet", "EmulatorOnly", "Px4VehicleHandle", "FlightResult",
           "RequestRefused", "VehicleHandle", "VehicleTruth", "ZenohRouter", "fly_scenario"]
