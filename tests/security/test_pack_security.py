"""Secured vehicles packed in one process (companion/pack.py): a session and a certificate
each, so the access control still binds every vehicle to its own keys; the process receives on
one of them only."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

from msgspec.structs import replace

from companion.bus import Bus, session_key
from companion.buslink import BusLink
from companion.config import CompanionConfig, load_config
from companion.pack import run_pack
from companion.schema import SCHEMA_VERSION, VehicleState

from .conftest import FLEET, MEMBERS, Inbox, Sessions, settings
from .test_bus_access import F, _no_forged

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"


def _configs(authority: Path, router: str) -> list[CompanionConfig]:
    base = load_config(EXAMPLE, 0)  # the fakes below never fly
    base = replace(base, fleet=replace(base.fleet, name=FLEET), members=MEMBERS,
                   fleet_formations={m: "" for m in MEMBERS})
    return [replace(base, vehicle_id=m,
                    zenoh=settings(authority, f"vehicle-{m}", connect=[router]))
            for m in MEMBERS]


async def test_packed_secured_vehicles_each_get_a_session_and_speak_only_for_themselves(
        sessions: Sessions, authority: Path, router: str) -> None:
    configs = _configs(authority, router)
    assert len({session_key(c) for c in configs}) == len(MEMBERS)
    insecure = [replace(c, zenoh=replace(configs[0].zenoh, tls_ca="", tls_certificate="",
                                         tls_private_key="", insecure=True)) for c in configs]
    assert len({session_key(c) for c in insecure}) == 1  # insecure: one shared session
    inbox = Inbox(sessions.role(authority, "monitor", connect=[router]), f"{F}/**")
    buses: dict[int, Bus] = {}
    heard_by_3: list[str] = []
    spoken = asyncio.Event()

    async def fly(config: CompanionConfig, stop: asyncio.Event, shared: tuple[Bus, BusLink]) -> int:
        bus, _ = shared
        buses[config.vehicle_id] = bus
        if config.vehicle_id == 3:  # vehicle 3's own session, in the process of 0 and 1
            bus.subscribe(f"{F}/vehicles/1/state", lambda key, payload: heard_by_3.append(key))
            await asyncio.to_thread(
                _no_forged, inbox, bus.session, (f"{F}/vehicles/3/state", b"own"),
                [(f"{F}/vehicles/1/state", b"forged"), (f"{F}/vehicles/0/decision", b"forged")])
            await spoken.wait()
        if config.vehicle_id == 1:  # a real state on vehicle 1's own session reaches vehicle 3
            while not heard_by_3:
                bus.put(f"{F}/vehicles/1/state", _state(1))
                await asyncio.sleep(0.05)
            spoken.set()
        return 0

    assert await asyncio.wait_for(run_pack(configs, asyncio.Event(), fly), 60.0) == 0
    assert len({id(bus) for bus in buses.values()}) == len(MEMBERS)
    # One session receives for the process: the first one's; the others only publish.
    assert buses[0].listener is None and buses[1].listener is buses[3].listener is buses[0]
    assert heard_by_3 and set(buses[0]._handlers) == {f"{F}/vehicles/1/state"}
    assert not buses[1]._handlers and not buses[3]._handlers


def _state(vehicle: int) -> VehicleState:
    return VehicleState(SCHEMA_VERSION, vehicle, time.time(), (0.0, 0.0, -5.0), (0.0, 0.0, 0.0),
                        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), MEMBERS.index(vehicle), "OFFBOARD",
                        True, 0, "flying")
