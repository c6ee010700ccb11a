"""PX4-SITL-style MAVLink vehicle emulator (see README.md).

Public API::

    from sim.emulator import Fleet, PortBases, start_fleet
    async with Fleet(3, PortBases(api_bind=..., api_remote=..., gcs_bind=None),
                     starts_ned_m=[(0, 0, 0), (0, 5, 0), (0, 10, 0)]) as fleet:
        ...  # vehicle i: MAVSDK connects with udpin://0.0.0.0:<api_remote + i>
"""

from .disturbances import NoiseConfig, WindConfig
from .fleet import Fleet, PortBases, start_fleet
from .geo import PX4_SITL_HOME, GeoPoint
from .modes import FlightMode
from .vehicle import Vehicle, VehicleConfig

__all__ = [
    "Fleet", "FlightMode", "GeoPoint", "NoiseConfig", "PX4_SITL_HOME", "PortBases", "Vehicle",
    "VehicleConfig", "WindConfig", "start_fleet",
]
