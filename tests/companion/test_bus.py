"""The Zenoh bus on loopback: typed delivery into asyncio; garbage and NaN ignored and counted."""

from __future__ import annotations

import asyncio
import math

import msgspec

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


def test_the_finite_check_by_one_sum_answers_as_the_check_of_each_field():
    """``schema._finite`` (one sum of the floats, field by field only when the sum is not
    finite) against ``schema._finite_each`` on every float of a state and a decision set to
    NaN, +-inf, the largest finite floats (whose sum overflows) and ordinary values."""
    from companion.schema import DecisionMsg, _finite, _finite_each, _float_fields

    decision = DecisionMsg(SCHEMA_VERSION, 1, 1.0, (0.0, 0.0, 0.0), True, 0, 0, 10, False,
                           "formation", (), math.inf, 0.001, 0.01, (0.0, 0.0, 0.0), 0.9, 5, 0)
    special = [math.nan, math.inf, -math.inf, 1.7e308, -1.7e308, 0.0, -3.5, 1e-300]
    checked = 0
    for payload in (_state(1.0), decision):
        scalars, vectors = _float_fields(type(payload))
        for name in scalars + vectors:
            for value in special:
                old = getattr(payload, name)
                new = value if name in scalars else (value,) * len(old) if old else (value,)
                changed = msgspec.structs.replace(payload, **{name: new})
                for other in (changed, msgspec.structs.replace(changed, t_s=1.7e308)
                              if isinstance(changed, DecisionMsg) else
                              msgspec.structs.replace(changed, plan_t_s=1.7e308)):
                    assert _finite(other) == _finite_each(other), (name, value)
                    checked += 1
    assert checked > 100
    assert not _finite(_state(math.nan)) and _finite(_state(1.0))
    assert _finite(decision)  # time_to_collision_s inf: "no collision predicted"
