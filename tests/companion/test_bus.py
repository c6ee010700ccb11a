"""The Zenoh bus on loopback: typed delivery into asyncio; garbage and NaN ignored and counted."""

from __future__ import annotations

import asyncio
import math

from companion.bus import Bus
from companion.config import ZenohSettings
from companion.schema import SCHEMA_VERSION, VehicleState, encode
from sim.ports import free_tcp_port


def _state(x: float) -> VehicleState:
    return VehicleState(SCHEMA_VERSION, 1, 1.0, (x, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                        (0.0, 0.0, 0.0), 1, "OFFBOARD", True, 0, "flying")


async def test_garbage_and_nan_are_counted_and_valid_payloads_still_arrive():
    loop = asyncio.get_running_loop()
    port = free_tcp_port()
    rx = Bus.open(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"], insecure=True), "t", loop)
    tx = Bus.open(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], insecure=True), "t", loop)
    got: list[VehicleState] = []
    try:
        rx.subscribe(rx.keys.state("*"), lambda key, p: got.append(p))
        key = tx.keys.state(1)
        for _ in range(100):  # wait until the route exists (a first put can be lost)
            tx.put(key, _state(-1.0))
            await asyncio.sleep(0.02)
            if got:
                break
        got.clear()
        garbage = [b"", b"\xff" * 50, b"not msgpack at all", encode(_state(math.nan)),
                   encode(_state(math.inf)), encode(_state(1.0))[:-3]]
        for data in garbage:
            tx.put_raw(key, data)
        tx.put(key, _state(2.0))
        for _ in range(100):
            await asyncio.sleep(0.02)
            if got:
                break
        assert [s.position_ned_m[0] for s in got] == [2.0]
        assert rx.bad.count == len(garbage)
    finally:
        tx.close()
        rx.close()
