"""What a test holds for one emulated PX4: where to connect, its truth, its fault switches."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .process import ChildProcess

__all__ = ["VehicleHandle", "VehicleTruth"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class VehicleTruth:
    """The emulator's own state of a vehicle (not what MAVLink reports; no noise, no faults)."""

    sysid: int
    world_position_ned_m: Vec3  # shared world frame: the start offset plus the local position
    velocity_ned_mps: Vec3
    mode: str  # sim.emulator.FlightMode name, e.g. "OFFBOARD", "AUTO_LOITER" (Hold)
    armed: bool
    failsafe: bool
    landed: bool
    battery_remaining: float  # 0..1

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> VehicleTruth:
        return cls(int(d["sysid"]), tuple(d["world_position_ned_m"]), tuple(d["velocity_ned_mps"]),  # type: ignore[arg-type]
                   str(d["mode"]), bool(d["armed"]), bool(d["failsafe"]), bool(d["landed"]),
                   float(d["battery_remaining"]))


class VehicleHandle:
    """One emulated PX4 of an :class:`~sim.testkit.EmulatedFleet`.

    Connect with MAVSDK (``await sdk.add_any_connection(handle.mavsdk_url)``) or pymavlink
    (``mavutil.mavlink_connection(handle.pymavlink_url)``) to the vehicle's API/offboard link,
    as to PX4 SITL's 14540+i. ``gcs_port`` is where its GCS link sends (shared by the fleet,
    as every SITL instance sends to QGroundControl's 14550).
    """

    def __init__(self, control: ChildProcess, instance: int, mavlink_port: int, gcs_port: int | None,
                 start_ned_m: Vec3) -> None:
        self._control = control
        self.instance = instance
        self.sysid = instance + 1
        self.mavlink_port = mavlink_port
        self.gcs_port = gcs_port
        self.start_ned_m = start_ned_m

    @property
    def mavsdk_url(self) -> str:
        """For MAVSDK's ``add_any_connection``: it listens where the vehicle sends."""
        return f"udpin://127.0.0.1:{self.mavlink_port}"

    @property
    def pymavlink_url(self) -> str:
        """For pymavlink's ``mavlink_connection`` (the same link as ``mavsdk_url``: use one)."""
        return f"udpin:127.0.0.1:{self.mavlink_port}"

    @property
    def gcs_url(self) -> str | None:
        """MAVSDK-style URL of the GCS link (every vehicle of the fleet, told apart by sysid)."""
        return None if self.gcs_port is None else f"udpin://127.0.0.1:{self.gcs_port}"

    def truth(self) -> VehicleTruth:
        """The emulator's state of this vehicle now."""
        return VehicleTruth.from_json(self._call("state"))

    def __repr__(self) -> str:
        return f"VehicleHandle(sysid={self.sysid}, mavsdk_url={self.mavsdk_url!r})"

    def _call(self, op: str, **args: Any) -> Any:
        return self._control.request(op=op, vehicle=self.instance, **args)
