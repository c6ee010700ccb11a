"""Several vehicles in one process (companion/pack.py): shared session, isolated failures."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from msgspec.structs import replace

from companion.bus import Bus
from companion.buslink import BusLink
from companion.config import CompanionConfig, ZenohSettings, load_config
from companion.logs import VEHICLE
from companion.pack import parse_vehicles, run_pack
from companion.schema import SCHEMA_VERSION, Payload, VehicleState
from sim.ports import free_tcp_port

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"
#: Each healthy daemon stops once it heard this many states of the other.
HEARD = 5


def _state(vehicle: int, x: float) -> VehicleState:
    return VehicleState(SCHEMA_VERSION, vehicle, 1.0 + x, (x, 0.0, 0.0), (0.0, 0.0, 0.0),
                        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), vehicle, "OFFBOARD", True, 0, "flying")


def _configs(listen_ports: list[int]) -> list[CompanionConfig]:
    base = load_config(EXAMPLE, 0)  # ids beyond the file's: the fakes below never fly
    return [replace(base, vehicle_id=vehicle,
                    zenoh=ZenohSettings(connect=[], listen=[f"tcp/127.0.0.1:{port}"],
                                        insecure=True))
            for vehicle, port in enumerate(listen_ports)]


def test_vehicle_lists_parse_and_bad_ones_say_what_is_expected() -> None:
    assert parse_vehicles("0-3") == [0, 1, 2, 3]
    assert parse_vehicles("5,0-1,1") == [0, 1, 5]
    for bad in ("", "a", "3-1", "0-300", "-1"):
        with pytest.raises(ValueError, match="expected"):
            parse_vehicles(bad)


async def test_a_failing_vehicle_leaves_the_others_of_its_process_flying() -> None:
    """Vehicle 1 subscribes a handler that raises on every sample, then its daemon dies; 0 and
    2 share the same session and still hear each other; the pack's exit code says 1."""
    port = free_tcp_port()
    heard: dict[int, list[int]] = {0: [], 2: []}
    seen: dict[int, tuple[int | None, int]] = {}

    async def fly(config: CompanionConfig, stop: asyncio.Event, shared: tuple[Bus, BusLink]) -> int:
        bus, _ = shared
        me = config.vehicle_id
        seen[me] = (VEHICLE.get(), id(bus))
        if me == 1:
            def broken(key: str, payload: Payload) -> None:
                raise ZeroDivisionError("a bug in vehicle 1's handler")
            bus.subscribe(bus.keys.state("*"), broken)
            raise RuntimeError("vehicle 1's daemon failed")

        def on_state(key: str, payload: Payload) -> None:
            if isinstance(payload, VehicleState) and payload.id != me:
                heard[me].append(payload.id)

        bus.subscribe(bus.keys.state("*"), on_state)
        for step in range(500):
            bus.put(bus.keys.state(me), _state(me, float(step)))
            if len(heard[me]) >= HEARD:
                return 0
            await asyncio.sleep(0.01)
        return 3

    code = await asyncio.wait_for(run_pack(_configs([port] * 3), asyncio.Event(), fly), 30.0)
    assert code == 1
    assert len(heard[0]) >= HEARD and set(heard[0]) == {2}
    assert len(heard[2]) >= HEARD and set(heard[2]) == {0}
    assert {v: s[0] for v, s in seen.items()} == {0: 0, 1: 1, 2: 2}  # each in its own context
    assert len({s[1] for s in seen.values()}) == 1  # one session for the three


async def test_vehicles_with_different_bus_settings_get_sessions_of_their_own() -> None:
    sessions: dict[int, int] = {}

    async def fly(config: CompanionConfig, stop: asyncio.Event, shared: tuple[Bus, BusLink]) -> int:
        sessions[config.vehicle_id] = id(shared[0])
        return 0

    port_a, port_b = free_tcp_port(), free_tcp_port()
    assert await run_pack(_configs([port_a, port_a, port_b]), asyncio.Event(), fly) == 0
    assert sessions[0] == sessions[1] != sessions[2]


async def test_a_raising_handler_is_counted_and_the_other_handlers_get_every_sample() -> None:
    loop = asyncio.get_running_loop()
    port = free_tcp_port()
    bus = Bus.open(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"], insecure=True), "t", loop)
    got: list[float] = []
    try:
        def broken(key: str, payload: Payload) -> None:
            raise ValueError("broken")

        bus.subscribe(bus.keys.state("*"), broken)
        bus.subscribe(bus.keys.state("*"), lambda key, p: got.append(p.position_ned_m[0]))
        for x in range(10):
            bus.put(bus.keys.state(1), _state(1, float(x)))
        for _ in range(200):
            if len(got) == 10:
                break
            await asyncio.sleep(0.01)
        assert got == [float(x) for x in range(10)]
        assert bus.handler_failed.count == 10
    finally:
        bus.close()


def test_run_takes_one_vehicle_or_a_list_and_a_bad_list_exits_2(capsys) -> None:
    from companion.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["run", "--config", "f", "--vehicles", "0-2,5"]).vehicles == [0, 1, 2, 5]
    for argv in (["run", "--config", "f"], ["run", "--config", "f", "--vehicles", "3-1"],
                 ["run", "--config", "f", "--vehicle", "1", "--vehicles", "0-1"]):
        with pytest.raises(SystemExit) as exit_:
            parser.parse_args(argv)
        assert exit_.value.code == 2
    assert "low to high" in capsys.readouterr().err
