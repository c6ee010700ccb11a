"""The testkit's ``px4-sitl`` backend: real PX4 SITL instances behind the testkit's handles.

Why a second backend: the emulator behaves like PX4 but is not PX4 (issue 26 measured slower
velocity and acceleration responses on the real one), so flight code should also be tested
against the real autopilot. What a real PX4 cannot give, the handles refuse loudly: the
emulator's truth, its parameter shortcut and its fault switches raise :class:`EmulatorOnly`
instead of doing nothing, so a test written for the emulator fails clearly rather than
passing without its fault.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sim.emulator import PX4_SITL_HOME, GeoPoint
from sim.emulator.geo import LocalProjection
from sim.px4sitl import Px4Fleet, Px4Instance, find_px4_sitl, free_instances

from .handle import Vec3, VehicleHandle

__all__ = ["EmulatorOnly", "Px4SitlVehicles", "Px4VehicleHandle"]


class EmulatorOnly(NotImplementedError):
    """Asked a real PX4 SITL vehicle for something only the emulator has (truth, faults)."""


class Px4VehicleHandle(VehicleHandle):
    """One real PX4 SITL instance of an :class:`~sim.testkit.EmulatedFleet` with
    ``backend="px4-sitl"``: where to connect (``mavsdk_url``, ``pymavlink_url``, ``sysid``,
    ``mavlink_port``, ``gcs_port``), its PX4 (``px4``: pid, log) and ``kill()`` as a crash.
    ``truth()``, ``param()`` and the fault switches raise :class:`EmulatorOnly`: read PX4's
    state and parameters over MAVLink (MAVSDK's telemetry and param plugins) instead."""

    def __init__(self, px4: Px4Instance, start_ned_m: Vec3) -> None:
        self.px4 = px4
        self.instance = px4.instance
        self.sysid = px4.system_id
        self.mavlink_port = px4.api_port
        self.gcs_port = px4.gcs_port
        self.start_ned_m = start_ned_m

    @property
    def mavsdk_url(self) -> str:
        return self.px4.mavsdk_url

    @property
    def pymavlink_url(self) -> str:
        return self.px4.pymavlink_url

    @property
    def gcs_url(self) -> str | None:
        """PX4's GCS link (every instance sends to 14550, as to QGroundControl)."""
        return f"udpin://0.0.0.0:{self.gcs_port}"

    @property
    def log_path(self) -> Path:
        return self.px4.log_path

    def kill(self) -> None:
        """SIGKILL this vehicle's PX4, as an autopilot crash (the link goes silent)."""
        import signal

        self.px4.signal(signal.SIGKILL)

    def __repr__(self) -> str:
        return f"Px4VehicleHandle(sysid={self.sysid}, mavsdk_url={self.mavsdk_url!r})"

    def _call(self, op: str, **fields: Any) -> Any:
        what = fields.get("call", "truth" if op == "state" else op)
        raise EmulatorOnly(
            f"{what}(): only the emulator backend has this; this vehicle is real PX4 SITL "
            f"(instance {self.instance}). Read its state and parameters over MAVLink (MAVSDK's "
            "telemetry and param plugins at mavsdk_url), or use backend=\"emulator\" for "
            "truth and fault injection")


class Px4SitlVehicles:
    """Starts and stops the real PX4s of a px4-sitl fleet (used by EmulatedFleet)."""

    def __init__(self, count: int, sitl_dir: str | os.PathLike[str] | None,
                 starts_ned_m: Sequence[Vec3], params: Mapping[str, float],
                 home: GeoPoint | None, log_dir: Path | None) -> None:
        self.sitl_dir = find_px4_sitl(sitl_dir)
        self.count = count
        self.starts_ned_m = list(starts_ned_m)
        self.params = dict(params)
        self.home = home or PX4_SITL_HOME
        self.log_dir = log_dir
        self.fleet: Px4Fleet | None = None

    def start(self, timeout_s: float) -> list[Px4VehicleHandle]:
        """Instances with free ports (others' PX4s keep theirs), each below its start."""
        instances = free_instances(self.count)
        origin = LocalProjection(self.home)
        spawns = [(*origin.to_global(n, e), self.home.alt_m) for n, e, _ in self.starts_ned_m]
        root = self.log_dir or Path(tempfile.mkdtemp(prefix="px4-sitl-fleet-"))
        fleet = Px4Fleet(self.sitl_dir, instances=instances, workdir=root / "px4",
                         spawns=spawns, params=self.params, log_dir=root)
        fleet.start(timeout_s)  # all stopped if one fails: the fleet can be started again
        self.fleet = fleet
        return [Px4VehicleHandle(px4, start) for px4, start in zip(fleet, self.starts_ned_m)]

    def stop(self) -> None:
        fleet, self.fleet = self.fleet, None
        if fleet is not None:
            fleet.stop()
