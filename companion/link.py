"""The vehicle link: MAVSDK 4.x (``mavsdk.asyncio``) to one PX4 over MAVLink.

Telemetry streams run as tasks that keep only the newest value with its receipt time (the
control loop wants the freshest state, never a backlog). Positions arrive in the vehicle's own
local NED frame (anchored where its EKF started); :class:`FrameMap` moves them into the fleet's
shared frame through the vehicle's global position.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from mavsdk import LogLevel, log_subscribe
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from .logs import event

log = logging.getLogger("companion.link")
mavsdk_log = logging.getLogger("mavsdk")
EARTH_RADIUS_M = 6371000.0
_MAVSDK_LEVELS = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO,
                  LogLevel.WARN: logging.WARNING, LogLevel.ERROR: logging.ERROR}


def _mavsdk_line(level: LogLevel, message: str, file: str | None, line: int) -> bool:
    """MAVSDK's own log lines as our JSON events (its default prints coloured text on stderr,
    which would break "every stderr line is JSON"); True suppresses its default print."""
    event(mavsdk_log, "mavsdk", _MAVSDK_LEVELS.get(level, logging.INFO), message=message,
          where=f"{file}:{line}" if file else None)
    return True


class LinkError(RuntimeError):
    """The vehicle could not be reached or refused a setup step (the message says which)."""


@dataclass(frozen=True)
class FrameMap:
    """Vehicle local NED -> fleet NED: a constant offset (both frames are level, north-aligned).

    The offset comes from one simultaneous pair of global and local positions. Global -> fleet
    uses an equirectangular projection around the fleet origin: over the few kilometres of a
    formation flight it differs from PX4's azimuthal projection by well under a centimetre.
    """

    offset_ned_m: np.ndarray

    @classmethod
    def from_fixes(cls, origin: tuple[float, float, float], lat_deg: float, lon_deg: float,
                   alt_amsl_m: float, local_ned_m: np.ndarray) -> FrameMap:
        lat0, lon0, alt0 = origin
        north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
        east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        fleet = np.array([north, east, alt0 - alt_amsl_m])
        return cls(fleet - local_ned_m)


@dataclass(frozen=True)
class OwnState:
    """Newest own telemetry, local NED of the vehicle, with its receipt time (wall clock)."""

    t_s: float
    position_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray


class VehicleLink:
    def __init__(self, sdk: Mavsdk, system: object) -> None:
        self.sdk = sdk
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.own: OwnState | None = None
        self.armed = False
        #: None until the first in-air report: a restarted daemon must not take off again.
        self.in_air: bool | None = None
        self.mode = "UNKNOWN"
        self._tasks: list[asyncio.Task[None]] = []

    @classmethod
    async def connect(cls, url: str, timeout_s: float) -> VehicleLink:
        log_subscribe(_mavsdk_line)
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            sdk.destroy()
            raise LinkError(f"no autopilot on {url} within {timeout_s:.0f} s")
        link = cls(sdk, system)
        link._tasks = [asyncio.create_task(c) for c in
                       (link._position(), link._armed(), link._in_air(), link._mode())]
        return link

    async def _position(self) -> None:
        async for pv in self.telemetry.subscribe_position_velocity_ned():
            p, v = pv.position, pv.velocity
            self.own = OwnState(time.time(), np.array([p.north_m, p.east_m, p.down_m]),
                                np.array([v.north_m_s, v.east_m_s, v.down_m_s]))

    async def _armed(self) -> None:
        async for armed in self.telemetry.subscribe_armed():
            self.armed = bool(armed)

    async def _in_air(self) -> None:
        async for in_air in self.telemetry.subscribe_in_air():
            self.in_air = bool(in_air)

    async def _mode(self) -> None:
        async for mode in self.telemetry.subscribe_flight_mode():
            self.mode = mode.name

    async def wait_healthy(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not await self.telemetry.health_all_ok():
            if time.monotonic() > deadline:
                raise LinkError(f"vehicle not healthy within {timeout_s:.0f} s "
                                f"({await self.telemetry.health()})")
            await asyncio.sleep(0.2)

    async def frame_map(self, origin: tuple[float, float, float], timeout_s: float) -> FrameMap:
        """Offset of this vehicle's local frame in the fleet frame (call while it is still)."""
        deadline = time.monotonic() + timeout_s
        while self.own is None:
            if time.monotonic() > deadline:
                raise LinkError("no local position")
            await asyncio.sleep(0.05)
        fix = await self.telemetry.position()
        local = self.own.position_ned_m
        if not math.isfinite(fix.latitude_deg):
            raise LinkError("no global position")
        return FrameMap.from_fixes(origin, fix.latitude_deg, fix.longitude_deg,
                                   fix.absolute_altitude_m, local)

    async def take_off(self, altitude_m: float, timeout_s: float) -> None:
        """Arm and climb to ``altitude_m`` above home (PX4 AUTO.TAKEOFF), unless already flying."""
        deadline = time.monotonic() + timeout_s
        while self.in_air is None and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        if self.in_air:
            event(log, "takeoff_skipped", why="already in the air (rejoining)")
            return
        await self.action.set_takeoff_altitude(altitude_m)
        await self.action.arm()
        start_d_m = self.own.position_ned_m[2] if self.own is not None else 0.0
        await self.action.takeoff()
        while self.own is None or start_d_m - self.own.position_ned_m[2] < 0.9 * altitude_m:
            if time.monotonic() > deadline:
                raise LinkError(f"did not reach {altitude_m} m within {timeout_s:.0f} s")
            await asyncio.sleep(0.1)

    async def start_offboard(self, attempts: int = 5, backoff_s: float = 0.5) -> None:
        """First setpoint (hover), then offboard; retries with doubling backoff, then raises."""
        for attempt in range(1, attempts + 1):
            try:
                await self.offboard.set_acceleration_ned(AccelerationNed(0.0, 0.0, 0.0))
                await self.offboard.start()
                event(log, "offboard_started", attempt=attempt)
                return
            except MavsdkError as exc:
                event(log, "offboard_refused", logging.WARNING, attempt=attempt, why=str(exc),
                      retry_in_s=backoff_s)
                await asyncio.sleep(backoff_s)
                backoff_s *= 2.0
        raise LinkError(f"offboard refused {attempts} times")

    async def set_acceleration(self, accel_ned_mps2: np.ndarray) -> None:
        a = accel_ned_mps2
        await self.offboard.set_acceleration_ned(AccelerationNed(float(a[0]), float(a[1]), float(a[2])))

    async def stop_offboard(self) -> None:
        """Stop streaming; PX4 goes to Hold (or, if the command is lost, its offboard failsafe)."""
        try:
            await asyncio.wait_for(self.offboard.stop(), 3.0)
        except (MavsdkError, asyncio.TimeoutError) as exc:
            event(log, "offboard_stop_failed", logging.WARNING, why=str(exc) or "timeout")

    async def land(self) -> None:
        await self.action.land()

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self.sdk.destroy()
