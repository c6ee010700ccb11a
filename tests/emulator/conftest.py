"""Shared helpers: free UDP ports, a running fleet, a pymavlink client, a MAVSDK drone, and a
hand-stepped vehicle for physics tests."""

from __future__ import annotations

import asyncio
import collections
import os
import time
from collections.abc import AsyncIterator, Callable

import pytest

os.environ.setdefault("MAVLINK20", "1")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from sim.emulator import Fleet, PortBases  # noqa: E402
from sim.ports import free_udp_block  # noqa: E402


def free_ports(count: int) -> PortBases:
    """Port bases for count vehicles, API link only (no GCS traffic to 14550 from tests)."""
    return PortBases(api_bind=free_udp_block(count), api_remote=free_udp_block(count), gcs_bind=None)


@pytest.fixture
async def fleet1() -> AsyncIterator[Fleet]:
    async with Fleet(1, free_ports(1)) as fleet:
        yield fleet


_STREAMED = {"HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
             "ODOMETRY", "ALTITUDE", "SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "VFR_HUD", "TIMESYNC",
             "SYSTEM_TIME", "POSITION_TARGET_LOCAL_NED", "BATTERY_STATUS"}


class Client:
    """A pymavlink GCS-side endpoint listening where the emulator sends (like MAVSDK's udpin)."""

    def __init__(self, port: int, sysid: int = 245, compid: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid, dialect="common")
        self.mav: mavlink2.MAVLink = self.conn.mav
        self.texts: list[str] = []  # every STATUSTEXT seen, whatever was being waited for
        self._backlog: collections.deque[object] = collections.deque(maxlen=500)

    def close(self) -> None:
        self.conn.close()

    async def arecv(self, msg_type: str | list[str], timeout_s: float = 3.0,
                    cond: Callable[[object], bool] | None = None) -> object | None:
        """recv without blocking the loop the emulator runs in."""
        types = {msg_type} if isinstance(msg_type, str) else set(msg_type)

        def wanted(m: object) -> bool:
            return m.get_type() in types and (cond is None or cond(m))

        # Replies can overtake each other (a requested message precedes its ack): look back first.
        for m in list(self._backlog):
            if wanted(m):
                self._backlog.remove(m)
                return m
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while True:
                m = self.conn.recv_match(blocking=False)
                if m is None:
                    break
                if m.get_type() == "STATUSTEXT":
                    self.texts.append(m.text)
                if wanted(m):
                    return m
                if m.get_type() not in _STREAMED:
                    self._backlog.append(m)
            await asyncio.sleep(0.01)
        return None

    def flush(self) -> None:
        self._backlog.clear()
        while self.conn.recv_match(blocking=False) is not None:
            pass

    async def connected(self, timeout_s: float = 3.0) -> object:
        """Wait for a heartbeat, then send one so the emulator knows where we are."""
        hb = await self.arecv("HEARTBEAT", timeout_s)
        assert hb is not None, "no HEARTBEAT from emulator"
        self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        return hb

    async def command(self, command: int, *params: float, target: int = 1, timeout_s: float = 2.0,
                      use_int: bool = False) -> object | None:
        p = list(params) + [0.0] * (7 - len(params))
        if use_int:
            self.mav.command_int_send(target, 1, mavlink2.MAV_FRAME_GLOBAL, command, 0, 0,
                                      *p[:4], int(p[4]), int(p[5]), p[6])
        else:
            self.mav.command_long_send(target, 1, command, 0, *p)
        return await self.arecv("COMMAND_ACK", timeout_s, cond=lambda m: m.command == command)


@pytest.fixture
async def client(fleet1: Fleet) -> AsyncIterator[Client]:
    c = Client(fleet1.ports.api_remote)
    await c.connected()
    yield c
    c.close()


class Bench:
    """One Vehicle stepped by hand on a simulated clock: no sockets, no wall time.

    Commands go through the vehicle's MAVLink handler as a client's would (the replies are
    dropped: the links are never opened), so physics tests run in a fraction of real time."""

    DT_S = 0.004

    def __init__(self, **config: object) -> None:
        from sim.emulator.vehicle import Vehicle, VehicleConfig

        self.t_s = 0.0
        self.v = Vehicle(VehicleConfig(0, 0, ("127.0.0.1", 9), **config), clock=lambda: self.t_s)  # type: ignore[arg-type]
        self._mav = mavlink2.MAVLink(None, 245, 190)

    def cmd(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.v.handle(self._mav.command_long_encode(1, 1, command, 0, *p), self.v.api_link, ("127.0.0.1", 9))

    def run(self, seconds: float, every: Callable[[], None] | None = None) -> None:
        for _ in range(int(round(seconds / self.DT_S))):
            self.t_s += self.DT_S
            self.v.step(self.DT_S)
            if every is not None:
                every()

    def hover(self) -> None:
        """Arm and take off to MIS_TAKEOFF_ALT, then settle in Hold."""
        nan = float("nan")
        self.cmd(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.cmd(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan)
        self.run(6.0)
        assert self.v.mode.name == "AUTO_LOITER" and abs(self.v.body.pos_ned_m[2] + 2.5) < 0.2


class Drone:
    """The MAVSDK plugins the tests use, on one autopilot."""

    def __init__(self, system: object) -> None:
        self.system = system
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.param = ParamAsync(system)


async def connect(sdk: Mavsdk, port: int) -> Drone:
    await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
    system = await sdk.first_autopilot(timeout_s=10.0)
    assert system is not None, "MAVSDK found no autopilot"
    return Drone(system)


async def wait_for(predicate: object, timeout_s: float, period_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await predicate():  # type: ignore[operator]
            return True
        await asyncio.sleep(period_s)
    return False


@pytest.fixture
async def flying() -> AsyncIterator[tuple[Fleet, Drone]]:
    """One vehicle connected, healthy, armed and hovering at MIS_TAKEOFF_ALT (2.5 m)."""
    ports = free_ports(1)
    async with Fleet(1, ports) as fleet:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            drone = await connect(sdk, ports.api_remote)
            assert await wait_for(drone.telemetry.health_all_ok, 10.0), await drone.telemetry.health()
            await drone.action.arm()
            assert await wait_for(drone.telemetry.armed, 2.0)  # armed shows with the next 1 Hz HEARTBEAT
            await drone.action.takeoff()

            async def hovering() -> bool:
                pv = await drone.telemetry.position_velocity_ned()
                return (await drone.telemetry.flight_mode() == FlightMode.HOLD
                        and abs(pv.position.down_m + 2.5) < 0.3 and await drone.telemetry.in_air())
            assert await wait_for(hovering, 12.0)
            yield fleet, drone
