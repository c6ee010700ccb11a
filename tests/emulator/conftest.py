"""Shared helpers: free UDP ports, a running fleet, a pymavlink client."""

from __future__ import annotations

import asyncio
import collections
import os
import time
from typing import AsyncIterator, Callable

import pytest

os.environ.setdefault("MAVLINK20", "1")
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
