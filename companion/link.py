"""The vehicle link: MAVSDK 4.x (``mavsdk.asyncio``) to one PX4 over MAVLink.

Telemetry streams keep only the newest value (the control loop wants the freshest state,
never a backlog). Own position and velocity come from PX4's LOCAL_POSITION_NED (MAVSDK's
``mavlink_direct``, taken on MAVSDK's own thread), stamped with their *measurement* time: the
message's ``time_boot_ms`` mapped to the fleet clock by :class:`BootClock`. Why not the receipt
time: a companion that was frozen (SIGSTOP, a stalled host) finds seconds of queued telemetry
on resume; stamped on receipt, a 3 s old position would look fresh and be published and flown
on. Samples no newer than the newest already used are dropped and counted. Positions arrive in
the vehicle's own local NED frame (anchored where its EKF started); :class:`FrameMap` moves
them into the fleet's shared frame through the vehicle's global position.
"""

from __future__ import annotations

import asyncio
import contextvars
import json
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from mavsdk import LogLevel, log_subscribe
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkError
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync, PositionNedYaw, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mavlink_direct import MavlinkMessage

from . import mavsdk_compat
from .logs import RateLimited, event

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
_mavsdk_log_routed = False


def _route_mavsdk_log() -> None:
    """MAVSDK's log into ours, once per process: it keeps one C callback, and replacing it
    frees the previous one while MAVSDK's threads may still call it (a process flying several
    vehicles crashed with SIGSEGV when each link subscribed its own)."""
    global _mavsdk_log_routed
    if not _mavsdk_log_routed:
        log_subscribe(_mavsdk_line)
        _mavsdk_log_routed = True


#: Streams of PX4's onboard link that the companion never reads once it flies (setup reads
#: GLOBAL_POSITION_INT for the frame map): ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50,
#: GLOBAL_POSITION_INT 50, ODOMETRY 30, ALTITUDE 10, GPS_RAW_INT 10, VFR_HUD 10,
#: POSITION_TARGET_LOCAL_NED 10: ~270 of PX4's ~320 messages/s. Turned off after setup with
#: MAV_CMD_SET_MESSAGE_INTERVAL (-1), as PX4 allows, so neither PX4 nor MAVSDK spends on them.
UNUSED_STREAMS = {"ATTITUDE": 30, "ATTITUDE_QUATERNION": 31, "GLOBAL_POSITION_INT": 33,
                  "ODOMETRY": 331, "ALTITUDE": 141, "GPS_RAW_INT": 24, "VFR_HUD": 74,
                  "POSITION_TARGET_LOCAL_NED": 85}
MAV_CMD_SET_MESSAGE_INTERVAL = 511
#: Restored streams are flowing again after this (GLOBAL_POSITION_INT is 50 Hz).
STREAMS_BACK_S = 0.2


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


#: A sample whose receipt time advanced less than this share of its boot time since the
#: previous one arrived in a burst (a drained backlog): it is mapped, never fitted.
BURST_RATIO = 0.5


class BootClock:
    """PX4's boot time -> the fleet's wall clock, with the vehicle clock's rate as well as its
    offset.

    Each sample gives ``delay = receipt - boot``, which is the link delay plus the clocks'
    offset. The offset is not constant: PX4 SITL stamps ``time_boot_ms`` in lockstep
    simulation time, which runs a few per cent slower than the wall clock on a busy machine
    (and a real board drifts by ppm), so the delay grows or shrinks along a line. The line is
    the one under the delays that travelled fastest: the fastest delay of each ``bin_s`` of boot
    time, over the last ``window_s``, and the lower convex hull of those minima (as in Moon,
    Skelly and Towsley's skew estimation). The slope is the hull's over the last
    ``lookback_s``: from the newest minimum back to the hull vertex at least that far before
    it. Recent, it follows a rate that changes with the machine's load (lockstep SITL slows
    when other processes take the CPU); seconds long, its noise stays at a few ms. The line is
    then lowered to touch the lowest minimum of that span, so it lies under all of them (older
    minima are not its to touch: after a slow spell they lie under a line of today's rate
    and would pull it down by the whole spell). A sample faster than the line
    lowers it at once. A queued backlog (a frozen companion, a stalled host) arrives as a burst,
    samples whose receipt times advance far less than their boot times: it is mapped through
    the line but never fits it, so it can neither tilt the line nor pass for fresh. The rate is
    bounded by ``max_skew`` (a simulation at 0.8-1.2x).
    A boot time that jumps back (PX4 rebooted) starts over.
    """

    def __init__(self, window_s: float = 15.0, bin_s: float = 0.5, lookback_s: float = 2.0,
                 max_skew: float = 0.2) -> None:
        self.window_s = window_s
        self.bin_s = bin_s
        self.lookback_s = lookback_s
        self.max_skew = max_skew
        self._reset()

    def _reset(self) -> None:
        #: Closed bins: (boot time of the fastest sample, its delay), oldest first.
        self._bins: list[tuple[float, float]] = []
        self._bin_index: int | None = None
        self._bin_min: tuple[float, float] = (0.0, math.inf)
        self._last_boot_s = -math.inf
        self._last_sample: tuple[float, float] | None = None  # (boot, receipt) of the previous
        #: The line ``delay = intercept_s + skew * boot``.
        self.skew = 0.0
        self.intercept_s: float | None = None

    @property
    def rate(self) -> float:
        """Vehicle seconds per wall second (1.0 for a clock that keeps time)."""
        return 1.0 / (1.0 + self.skew)

    def to_wall(self, boot_s: float, receipt_s: float) -> float:
        """The wall-clock time at which a sample stamped ``boot_s`` was measured."""
        if boot_s < self._last_boot_s - 1.0:
            self._reset()
        self._last_boot_s = max(self._last_boot_s, boot_s)
        delay_s = receipt_s - boot_s
        previous, self._last_sample = self._last_sample, (boot_s, receipt_s)
        if previous is None or receipt_s - previous[1] >= BURST_RATIO * (boot_s - previous[0]):
            self._bin_sample(boot_s, delay_s)
        if self.intercept_s is None or delay_s < self.intercept_s + self.skew * boot_s:
            self.intercept_s = delay_s - self.skew * boot_s
        return boot_s + self.intercept_s + self.skew * boot_s

    def _bin_sample(self, boot_s: float, delay_s: float) -> None:
        index = math.floor(boot_s / self.bin_s)
        if self._bin_index is None:
            self._bin_index = index
        elif index > self._bin_index:
            self._close_bin()
            self._bin_index = index
        if delay_s < self._bin_min[1]:
            self._bin_min = (boot_s, delay_s)

    def _close_bin(self) -> None:
        if math.isfinite(self._bin_min[1]):
            self._bins.append(self._bin_min)
        self._bin_min = (0.0, math.inf)
        newest_s = self._bins[-1][0] if self._bins else 0.0
        while self._bins and self._bins[0][0] < newest_s - self.window_s:
            self._bins.pop(0)
        self._fit()

    def _fit(self) -> None:
        points = self._bins
        if len(points) < 2:
            return
        hull: list[tuple[float, float]] = []  # lower hull, monotone chain (boot times rise)
        for p in points:
            while len(hull) >= 2 and _cross(hull[-2], hull[-1], p) <= 0.0:
                hull.pop()
            hull.append(p)
        (b1, d1), at_s = hull[-1], hull[-1][0] - self.lookback_s
        b0, d0 = next((p for p in reversed(hull) if p[0] <= at_s), hull[0])
        if b1 <= b0:
            return
        skew = (d1 - d0) / (b1 - b0)
        self.skew = min(self.max_skew, max(-self.max_skew, skew))
        self.intercept_s = min(d - self.skew * b for b, d in points if b >= b0)


def _cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


@dataclass(frozen=True)
class OwnState:
    """Newest own telemetry, local NED of the vehicle, with its measurement time (fleet clock)."""

    t_s: float
    position_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray


class VehicleLink:
    def __init__(self, sdk: Mavsdk, system: object) -> None:
        self.sdk = sdk
        self.telemetry = TelemetryAsync(system)
        self.direct = MavlinkDirectAsync(system)
        self.clock = BootClock()
        #: Own samples dropped: older than the newest already used, or not finite.
        self.dropped = RateLimited(log, "telemetry_sample_dropped")
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.param = ParamAsync(system)
        self.own: OwnState | None = None
        self.armed = False
        #: None until the first in-air report: a restarted daemon must not take off again.
        self.in_air: bool | None = None
        self.mode = "UNKNOWN"
        #: The autopilot's MAVLink system id (from its first LOCAL_POSITION_NED).
        self.system_id: int | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._position_handle: object | None = None

    @classmethod
    async def connect(cls, url: str, timeout_s: float) -> VehicleLink:
        _route_mavsdk_log()
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            sdk.destroy()
            raise LinkError(f"no autopilot on {url} within {timeout_s:.0f} s")
        link = cls(sdk, system)
        link._subscribe_position()
        link._tasks = [asyncio.create_task(c) for c in (link._armed(), link._in_air(), link._mode())]
        return link

    def _subscribe_position(self) -> None:
        """LOCAL_POSITION_NED straight on MAVSDK's thread, not through its asyncio wrapper: the
        wrapper wakes the loop for every sample (30 a second per vehicle) only to queue it,
        while the control loop reads just the newest at its tick. The callback keeps it (one
        attribute set) in the daemon's logging context, and the receipt time is the arrival's,
        not the loop's next turn. Unsubscribed by :meth:`close`."""
        context = contextvars.copy_context()

        def on_message(message: MavlinkMessage, _user_data: object) -> None:
            context.run(self._on_position_message, message)

        self._position_handle = mavsdk_compat.subscribe_message(
            self.direct, "LOCAL_POSITION_NED", on_message)

    def _on_position_message(self, message: MavlinkMessage) -> None:
        try:
            self.system_id = message.system_id
            self.on_local_position(message.fields_json, time.time())
        except Exception as exc:  # noqa: BLE001  on MAVSDK's thread: said, and the next one comes
            self.dropped.hit(why=f"{type(exc).__name__}: {exc}"[:200])

    def on_local_position(self, fields_json: str, receipt_s: float) -> None:
        """One LOCAL_POSITION_NED: keep it if it is finite and newer than what we have."""
        try:
            f = json.loads(fields_json)
            boot_s = float(f["time_boot_ms"]) / 1e3
            pos = np.array([f["x"], f["y"], f["z"]], dtype=float)
            vel = np.array([f["vx"], f["vy"], f["vz"]], dtype=float)
        except (ValueError, KeyError, TypeError):
            self.dropped.hit(why="undecodable LOCAL_POSITION_NED")
            return
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            self.dropped.hit(why="non-finite position or velocity")
            return
        t_meas = self.clock.to_wall(boot_s, receipt_s)
        if self.own is not None and t_meas <= self.own.t_s:
            self.dropped.hit(why="older than the newest sample already used",
                             age_s=round(receipt_s - t_meas, 3))
            return
        self.own = OwnState(t_meas, pos, vel)

    async def _armed(self) -> None:
        async for armed in self.telemetry.subscribe_armed():
            self.armed = bool(armed)

    async def _in_air(self) -> None:
        async for in_air in self.telemetry.subscribe_in_air():
            self.in_air = bool(in_air)

    async def _mode(self) -> None:
        async for mode in self.telemetry.subscribe_flight_mode():
            if mode.name != self.mode:
                event(log, "mode_changed", logging.WARNING if self.mode == "OFFBOARD" else
                      logging.INFO, frm=self.mode, to=mode.name,
                      why="PX4 left offboard (failsafe, pilot or command)"
                      if self.mode == "OFFBOARD" else None)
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
        await self.quiet_streams(False)  # a previous daemon may have turned them off:
        await asyncio.sleep(STREAMS_BACK_S)  # then its last global position is stale
        fix = await self.telemetry.position()
        local = self.own.position_ned_m
        if not math.isfinite(fix.latitude_deg):
            raise LinkError("no global position")
        return FrameMap.from_fixes(origin, fix.latitude_deg, fix.longitude_deg,
                                   fix.absolute_altitude_m, local)

    async def horizontal_speed_limit(self) -> float | None:
        """PX4's MPC_XY_VEL_MAX (m/s), which caps the velocity of trajectory setpoints; None
        when PX4 does not say (the check it serves is advice, never a reason not to fly)."""
        try:
            value = float(await asyncio.wait_for(self.param.get_param_float("MPC_XY_VEL_MAX"),
                                                 3.0))
        except (TimeoutError, MavsdkError) as exc:
            event(log, "param_unread", logging.WARNING, param="MPC_XY_VEL_MAX",
                  why=str(exc) or "timeout")
            return None
        return value if math.isfinite(value) else None

    async def quiet_streams(self, quiet: bool = True) -> None:
        """Ask PX4 to stop (``quiet``; else to restore at their default rates) the onboard
        streams the companion does not read once it flies. Best effort: a PX4 that refuses
        keeps sending them, which costs CPU, not safety. A daemon restarted in the air restores
        them first, as its setup reads the global position again."""
        if self.system_id is None:
            return
        for name, msg_id in UNUSED_STREAMS.items():
            fields = {"target_system": self.system_id, "target_component": 1,
                      "command": MAV_CMD_SET_MESSAGE_INTERVAL, "confirmation": 0,
                      "param1": float(msg_id), "param2": -1.0 if quiet else 0.0, "param3": 0.0,
                      "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
            try:
                await self.direct.send_message(MavlinkMessage(
                    "COMMAND_LONG", 0, 0, self.system_id, 1, json.dumps(fields)))
            except MavsdkError as exc:
                event(log, "stream_not_quieted", logging.WARNING, stream=name, why=str(exc))
                return
        event(log, "streams_quieted" if quiet else "streams_restored", streams=sorted(UNUSED_STREAMS),
              why="not read after setup; saves PX4, the link and MAVSDK the work" if quiet
              else "the setup reads the global position")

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
        """First setpoint (hold here: the newest own position, at rest), then offboard; retries
        with doubling backoff, then raises."""
        for attempt in range(1, attempts + 1):
            try:
                here = self.own.position_ned_m if self.own is not None else np.full(3, math.nan)
                await self.set_setpoint(here, np.zeros(3), np.zeros(3))
                await self.offboard.start()
                event(log, "offboard_started", attempt=attempt)
                return
            except MavsdkError as exc:
                event(log, "offboard_refused", logging.WARNING, attempt=attempt, why=str(exc),
                      retry_in_s=backoff_s)
                await asyncio.sleep(backoff_s)
                backoff_s *= 2.0
        raise LinkError(f"offboard refused {attempts} times")

    async def set_setpoint(self, position_ned_m: np.ndarray, velocity_ned_mps: np.ndarray,
                           accel_ned_mps2: np.ndarray) -> None:
        """Stream one trajectory setpoint, in the vehicle's local NED: where it should be, how
        fast, and the acceleration as feed-forward (yaw NaN: PX4 holds the heading, as with an
        acceleration-only setpoint). Why not the acceleration alone: MAVSDK repeats the last
        setpoint at 20 Hz, and PX4 flies an acceleration-only one with no speed limit, so a
        starved companion's vehicle accelerated on (18 m/s at a ``v_max`` of 6 in overloaded
        flights); a late trajectory setpoint is a point to brake to instead.

        Called on the loop, not through MAVSDK's asyncio wrapper: the wrapper hands every call
        to a thread of the default executor (a future, a thread wake and a loop wake per
        setpoint, 20 a second per vehicle), yet this one returns at once (MAVSDK queues one
        SET_POSITION_TARGET_LOCAL_NED and waits for no ack). The wrapper's own plugin is used,
        not a second one: a second Offboard plugin would keep its own setpoint and resend it.
        Raises ``OffboardError`` (a ``MavsdkError``) as the wrapper."""
        p, v, a = (np.asarray(x, dtype=float) for x in (position_ned_m, velocity_ned_mps,
                                                         accel_ned_mps2))
        mavsdk_compat.set_position_velocity_acceleration_ned(
            self.offboard,
            PositionNedYaw(float(p[0]), float(p[1]), float(p[2]), math.nan),
            VelocityNedYaw(float(v[0]), float(v[1]), float(v[2]), math.nan),
            AccelerationNed(float(a[0]), float(a[1]), float(a[2])))

    async def stop_offboard(self) -> None:
        """Stop streaming; PX4 goes to Hold (or, if the command is lost, its offboard failsafe)."""
        try:
            await asyncio.wait_for(self.offboard.stop(), 3.0)
        except (TimeoutError, MavsdkError) as exc:
            event(log, "offboard_stop_failed", logging.WARNING, why=str(exc) or "timeout")

    async def land(self) -> None:
        await self.action.land()

    async def close(self) -> None:
        if self._position_handle is not None:
            mavsdk_compat.unsubscribe_message(self.direct, self._position_handle)
            self._position_handle = None
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self.sdk.destroy()
