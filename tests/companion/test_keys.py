"""The key layout (companion.keys) and the one Zenoh -> asyncio bridge (companion.bus.LoopBridge)."""

from __future__ import annotations

import asyncio

from companion.bus import LoopBridge
from companion.keys import Keys, parse_any

K = Keys("f1")


def test_every_built_key_parses_back_to_its_kind_and_id() -> None:
    built = {K.state(3): ("state", "3"), K.decision(3): ("decision", "3"),
             K.obstacle("rock"): ("obstacle", "rock"), K.alive(7): ("alive", "7"),
             K.mission: ("mission", "")}
    assert {key: K.parse(key) for key in built} == built
    assert K.state(3) == "fleet/f1/vehicles/3/state"


def test_other_fleets_and_unknown_paths_do_not_parse() -> None:
    for key in ("fleet/f2/vehicles/3/state", "fleet/f1/vehicles/3/pose", "fleet/f1/x/y/z",
                "fleet/f1/mission/extra", "monitor/bad_samples", "fleet/f1"):
        assert K.parse(key) is None, key


def test_keys_of_any_fleet_parse_with_their_fleet() -> None:
    assert parse_any("fleet/north/vehicles/0/state") == ("north", "state", "0")
    assert parse_any("fleet/south/alive/1") == ("south", "alive", "1")
    assert parse_any("fleet/south/mission") == ("south", "mission", "")
    for key in ("fleet//vehicles/0/state", "fleet/north/x", "monitor/bad_samples", "fleet"):
        assert parse_any(key) is None, key


def test_rename_moves_any_fleet_key_and_leaves_the_rest() -> None:
    assert Keys("replay").rename("fleet/f1/vehicles/0/state") == "fleet/replay/vehicles/0/state"
    assert Keys("replay").rename("fleet/other/alive/2") == "fleet/replay/alive/2"
    assert Keys("replay").rename("monitor/bad_samples") == "monitor/bad_samples"


async def test_bridge_delivers_in_order_and_drops_beyond_its_bound() -> None:
    bridge = LoopBridge(asyncio.get_running_loop(), max_pending=3)
    got: list[int] = []
    callback = bridge.callback(got.append, lambda sample: (sample,))
    for k in range(5):  # the loop does not run in between: a stalled loop
        callback(k)
    await asyncio.sleep(0.01)
    assert got == [0, 1, 2] and bridge.dropped.count == 2
    callback(5)
    await asyncio.sleep(0.01)
    assert got == [0, 1, 2, 5] and bridge.dropped.count == 2
