"""The monitor shows each vehicle's clock offset (host minus its vehicle's GPS time) in the
table, the page and ``--once --json``, and alarms beyond the bound the consensus tolerates."""

from __future__ import annotations

import json

from rich.console import Console

from companion.monitor.model import FleetModel
from companion.monitor.table import render
from companion.schema import SCHEMA_VERSION, VehicleState, encode

F, T = "m", 1000.0


def state(vid: int, offset_s: float, known: bool = True, base: str = "host") -> bytes:
    s = VehicleState(SCHEMA_VERSION, vid, T, (10.0 * vid, 0.0, -10.0), (0.0,) * 3, (0.0,) * 3,
                     (0.0, 0.0, -10.0), vid, "OFFBOARD", True, 0, "flying",
                     clock_offset_s=offset_s, clock_known=known, time_base=base)
    return encode(s)


def test_each_vehicles_clock_offset_is_shown_and_one_beyond_the_bound_alarms() -> None:
    m = FleetModel(F, d_safe_m=1.0)
    for vid, payload in enumerate((state(0, -0.0312), state(1, 0.2), state(2, 0.0, known=False),
                                   state(3, 0.004, base="gps"))):
        m.on_token(f"fleet/{F}/alive/{vid}", True)
        m.on_sample(f"fleet/{F}/vehicles/{vid}/state", payload, T)
    snap = m.snapshot(T + 0.1)
    json.dumps(snap, allow_nan=False)
    clocks = {v["id"]: v["clock"] for v in snap["vehicles"]}
    assert clocks[0] == {"offset_ms": -31.2, "time_base": "host", "beyond_bound": False}
    assert clocks[1]["beyond_bound"] and clocks[2]["offset_ms"] is None
    alarms = {v["id"]: v["alarms"] for v in snap["vehicles"]}
    assert alarms[1] == ["clock offset"] and alarms[0] == alarms[2] == alarms[3] == []
    console = Console(width=250, record=True)
    console.print(render(snap))
    text = console.export_text()
    assert "clock ms" in text and "-31.2" in text and "+200.0" in text and "+4.0 gps" in text
