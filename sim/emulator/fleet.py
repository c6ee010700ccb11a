"""N emulated vehicles in one process on one fixed-rate clock.

A single timer steps every vehicle's physics at the physics rate (250 Hz by
default) and then lets each link send whatever streams are due, so the cost
is one wake-up per tick for the whole fleet rather than one per vehicle or
per stream.  Falling behind is caught up with extra fixed steps (bounded),
so simulated time never depends on message traffic.

Use it inside an existing asyncio loop (``async with Fleet(...)``, or
``await fleet.start()`` / ``await fleet.stop()``), or in a background thread
(``fleet.start_in_thread()`` / ``fleet.stop_thread()``).
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from companion.structs import Vec3

from .disturbances import NoiseConfig, WindConfig
from .geo import PX4_SITL_HOME, GeoPoint
from .traffic import Traffic
from .vehicle import Vehicle, VehicleConfig

__all__ = ["SITL_SPACING_M", "Fleet", "PortBases", "start_fleet"]

log = logging.getLogger("sim.emulator")

MAX_CATCHUP_STEPS = 25
SITL_SPACING_M = 3.0  # sitl_multiple_run.sh spawns instance N at y = 3 N (Gazebo's y is north)


@dataclass(frozen=True)
class PortBases:
    """PX4 SITL's port layout; vehicle i uses base + i (the GCS remote is shared)."""

    api_bind: int = 14580
    api_remote: int = 14540
    gcs_bind: int | None = 18570  # None: no GCS link
    gcs_remote: int = 14550
    host: str = "127.0.0.1"


class Fleet:
    """Runs N Vehicles; vehicle i has sysid i+1 and ports base+i.  Without starts, vehicle i
    stands 3 m north of vehicle i-1, as PX4's multi-vehicle SITL script spawns them.

    ``only`` runs just those instances of the N (each keeping its sysid, ports, start and
    seed): one PX4 per host when every vehicle's companion runs on a machine of its own."""

    def __init__(
        self,
        count: int,
        ports: PortBases = PortBases(),
        starts_ned_m: Sequence[Vec3] | None = None,
        home: GeoPoint = PX4_SITL_HOME,
        params: Mapping[str, float] | None = None,
        wind: WindConfig | None = None,
        noise: NoiseConfig | None = None,
        seed: int = 0,
        physics_rate_hz: float = 250.0,
        only: Sequence[int] | None = None,
        traffic: Traffic | None = None,
    ) -> None:
        if count < 1:
            raise ValueError("count must be at least 1")
        if only is not None and not (only and all(0 <= i < count for i in only)):
            raise ValueError(f"--vehicle must name vehicles 0..{count - 1}, got {list(only)}")
        if starts_ned_m is not None and len(starts_ned_m) < count:
            raise ValueError(f"{count} vehicles but only {len(starts_ned_m)} starts")
        self.ports = ports
        #: Simulated ADS-B traffic every vehicle's receiver hears (sim.emulator.traffic).
        self.traffic = traffic
        self.physics_dt_s = 1.0 / physics_rate_hz
        self.steps = 0
        self.overruns = 0
        self._t0 = time.monotonic()
        self._task: asyncio.Task[None] | None = None
        self._thread: threading.Thread | None = None
        self._thread_loop: asyncio.AbstractEventLoop | None = None
        self.vehicles: list[Vehicle] = []
        for i in sorted(set(only)) if only is not None else range(count):
            start = (tuple(float(x) for x in starts_ned_m[i]) if starts_ned_m is not None
                     else (SITL_SPACING_M * i, 0.0, 0.0))
            config = VehicleConfig(
                instance=i,
                api_bind_port=ports.api_bind + i,
                api_remote=(ports.host, ports.api_remote + i),
                gcs_bind_port=None if ports.gcs_bind is None else ports.gcs_bind + i,
                gcs_remote=(ports.host, ports.gcs_remote),
                bind_host=ports.host,
                start_ned_m=start,  # type: ignore[arg-type]
                world_origin=home,
                params=dict(params or {}),
                wind=wind,
                noise=noise,
                seed=seed + i,
            )
            self.vehicles.append(Vehicle(config, self.clock))

    def vehicle(self, instance: int) -> Vehicle | None:
        """The vehicle of that instance number, if this fleet runs it."""
        return next((v for v in self.vehicles if v.config.instance == instance), None)

    def clock(self) -> float:
        """Seconds since the fleet was created: every vehicle's boot clock."""
        return time.monotonic() - self._t0

    def describe(self) -> list[str]:
        """One line per vehicle saying where to connect."""
        lines = []
        for v in self.vehicles:
            c = v.config
            line = (f"vehicle {c.instance}: sysid {c.sysid} start_ned {c.start_ned_m} | API udp "
                    f"{c.bind_host}:{c.api_bind_port} -> {c.api_remote[0]}:{c.api_remote[1]} "
                    f"(MAVSDK: udpin://0.0.0.0:{c.api_remote[1]})")
            if c.gcs_bind_port is not None:
                line += f" | GCS udp {c.bind_host}:{c.gcs_bind_port} -> {c.gcs_remote[0]}:{c.gcs_remote[1]}"
            lines.append(line)
        return lines

    # ---- asyncio API -------------------------------------------------------------
    async def start(self) -> None:
        """Bind every link and start the clock in the running loop."""
        try:
            for v in self.vehicles:
                await v.open()
        except OSError:
            self._close_links()
            raise
        self._task = asyncio.get_running_loop().create_task(self._run(), name="emulator-clock")

    async def stop(self) -> None:
        """Stop the clock and close every socket."""
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        self._close_links()

    async def __aenter__(self) -> Fleet:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    def _close_links(self) -> None:
        for v in self.vehicles:
            v.close()

    async def _run(self) -> None:
        dt = self.physics_dt_s
        next_s = time.monotonic()
        while True:
            now = time.monotonic()
            n = 0
            while next_s <= now and n < MAX_CATCHUP_STEPS:
                for v in self.vehicles:
                    self._guarded(v.step, dt)
                next_s += dt
                n += 1
                self.steps += 1
            if next_s <= now:
                self.overruns += 1
                next_s = now + dt
            t = self.clock()
            for v in self.vehicles:
                self._guarded(v.service_links, t)
            if self.traffic is not None:
                self._guarded(self._broadcast, time.time())
            await asyncio.sleep(max(0.0, next_s - time.monotonic()))

    def _broadcast(self, now_s: float) -> None:
        assert self.traffic is not None
        self.traffic.service(now_s, self.vehicles)

    def _guarded(self, fn: Callable[[float], None], arg: float) -> None:
        try:
            fn(arg)
        except Exception:  # one broken vehicle must not stop the fleet
            log.exception("emulator step failed")

    # ---- background-thread API ------------------------------------------------------
    def start_in_thread(self, timeout_s: float = 5.0) -> None:
        """Run the fleet on its own event loop in a daemon thread; returns once bound."""
        started = threading.Event()
        errors: list[BaseException] = []

        def runner() -> None:
            loop = asyncio.new_event_loop()
            self._thread_loop = loop
            try:
                loop.run_until_complete(self.start())
            except BaseException as exc:  # report bind errors to the caller
                errors.append(exc)
                started.set()
                loop.close()
                return
            started.set()
            try:
                loop.run_forever()
            finally:
                loop.run_until_complete(self.stop())
                loop.close()

        self._thread = threading.Thread(target=runner, name="emulator-fleet", daemon=True)
        self._thread.start()
        if not started.wait(timeout_s):
            raise TimeoutError("emulator fleet did not start")
        if errors:
            raise errors[0]

    def stop_thread(self, timeout_s: float = 5.0) -> None:
        if self._thread is None or self._thread_loop is None:
            return
        self._thread_loop.call_soon_threadsafe(self._thread_loop.stop)
        self._thread.join(timeout_s)
        self._thread = None


async def start_fleet(count: int, ports: PortBases = PortBases(), starts_ned_m: Sequence[Vec3] | None = None,
                      **kwargs: object) -> Fleet:
    """Create and start a Fleet in the running loop; stop it with ``await fleet.stop()``."""
    fleet = Fleet(count, ports, starts_ned_m, **kwargs)  # type: ignore[arg-type]
    await fleet.start()
    return fleet
