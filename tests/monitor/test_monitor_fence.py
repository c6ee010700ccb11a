"""Each formation's fence as the monitor shows it (no bus; docs/monitor.md): from the fleet
file given with ``--config``, then from the ``fence`` commands its members accepted; members
that fly different fences are shown apart; each vehicle's signed distance to the fence's
nearest edge (an alarm outside); the table's cells; ``--config`` reads the fleet file's fence."""

from __future__ import annotations

import json
from argparse import Namespace
from pathlib import Path

import pytest
from rich.console import Console

from companion.avoidance import Circle, Fence
from companion.geofence import fence_to_flat
from companion.monitor.cli import fleet_defaults
from companion.monitor.model import FleetModel
from companion.monitor.table import fence_cell, render_screen
from companion.schema import SCHEMA_VERSION, CommandAck, MissionCommand, VehicleState, encode

F = "m"
T = 1000.0
EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"
SQUARE = Fence(inclusion=(((-20.0, -20.0), (-20.0, 60.0), (120.0, 60.0), (120.0, -20.0)),),
               margin_m=1.0)
NEW = Fence(inclusion=(((-50.0, -50.0), (-50.0, 80.0), (150.0, 80.0), (150.0, -50.0)),),
            exclusion=(((40.0, 20.0), (50.0, 20.0), (45.0, 30.0)),),
            exclusion_circles=(Circle((10.0, 5.0), 2.0),), margin_m=2.0)


def put(m: FleetModel, key: str, data: bytes) -> None:
    m.on_sample(f"fleet/{F}/{key}", data, T)


def state(vid: int, pos: tuple[float, float, float]) -> bytes:
    return encode(VehicleState(SCHEMA_VERSION, vid, T, pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                               (100.0, 0.0, -10.0), vid, "OFFBOARD", True, 0, "flying", "a"))


def fence_command(seq: int, fence: Fence | None) -> bytes:
    return encode(MissionCommand(SCHEMA_VERSION, seq, "fence", T, ("a",), T,
                                 fence=fence_to_flat(fence)))


def ack(vid: int, seq: int, ok: bool, reason: str = "ok") -> bytes:
    return encode(CommandAck(SCHEMA_VERSION, vid, seq, "fence", ok, reason, T, "flying"))


def snap(m: FleetModel) -> dict:
    s = m.snapshot(T + 0.1)
    json.dumps(s, allow_nan=False)  # strict JSON: no inf/NaN anywhere
    return s


def test_the_fleet_files_fence_and_each_vehicles_distance_to_its_edge() -> None:
    m = FleetModel(F, fleet_formations={0: "a", 1: "a"}, fleet_fence=(SQUARE, False))
    put(m, "vehicles/0/state", state(0, (10.0, 0.0, -10.0)))
    put(m, "vehicles/1/state", state(1, (10.0, 65.0, -10.0)))  # 5 m east of the east edge
    s = snap(m)
    (f,) = s["formations"]
    assert f["fence"] == {"zones": 1, "inclusion_vertices": [4], "inclusion_circles": 0,
                          "exclusions": 0, "margin_m": 1.0, "source": "fleet file",
                          "agree": True, "from_px4": False,
                          "members": [{"id": 0, "source": "fleet file"},
                                      {"id": 1, "source": "fleet file"}]}
    v0, v1 = s["vehicles"]
    assert v0["fence"] == {"clearance_m": 20.0, "margin_m": 1.0, "source": "fleet file"}
    assert v1["fence"]["clearance_m"] == -5.0 and "outside fence" in v1["alarms"]
    assert "outside fence" not in v0["alarms"]
    assert fence_cell(f) == "inclusion 4 vertices, 0 exclusions, margin 1 m (fleet file)"


def test_without_a_fleet_file_or_a_fence_command_the_fence_is_unknown() -> None:
    m = FleetModel(F)
    put(m, "vehicles/0/state", state(0, (10.0, 0.0, -10.0)))
    s = snap(m)
    assert s["formations"][0]["fence"] is None and s["vehicles"][0]["fence"] is None
    assert fence_cell(s["formations"][0]) == "\u2014"
    # a fleet file without [fence]: no fence, said so; no distance
    m = FleetModel(F, fleet_formations={0: "a"}, fleet_fence=(None, False))
    put(m, "vehicles/0/state", state(0, (10.0, 0.0, -10.0)))
    s = snap(m)
    assert fence_cell(s["formations"][0]) == "no fence (fleet file)"
    assert s["vehicles"][0]["fence"] is None


def test_an_accepted_fence_command_is_the_formations_fence_and_a_refusal_shows_apart() -> None:
    m = FleetModel(F, fleet_formations={0: "a", 1: "a"}, fleet_fence=(SQUARE, True))
    put(m, "vehicles/0/state", state(0, (10.0, 0.0, -10.0)))
    put(m, "vehicles/1/state", state(1, (10.0, 10.0, -10.0)))
    put(m, "command", fence_command(7, NEW))
    put(m, "vehicles/0/ack", ack(0, 7, True))
    put(m, "vehicles/1/ack", ack(1, 7, False, "the vehicle's own position ... outside"))
    s = snap(m)
    (f,) = s["formations"]
    assert f["fence"]["source"] in ("command 7", "fleet file") and not f["fence"]["agree"]
    assert f["fence"]["members"] == [{"id": 0, "source": "command 7"},
                                     {"id": 1, "source": "fleet file"}]
    v0, v1 = s["vehicles"]
    # vehicle 0 flies the new fence: 10, 0 is 5 m from the exclusion circle's centre (r 2)
    assert v0["fence"] == {"clearance_m": pytest.approx(3.0), "margin_m": 2.0,
                           "source": "command 7"}
    assert v1["fence"]["source"] == "fleet file"  # it refused: it keeps the old one
    assert "MEMBERS DIFFER: 0 command 7, 1 fleet file" in fence_cell(f)
    # both accept the next one: they agree again
    put(m, "command", fence_command(8, NEW))
    put(m, "vehicles/0/ack", ack(0, 8, True))
    put(m, "vehicles/1/ack", ack(1, 8, True))
    f = snap(m)["formations"][0]
    assert f["fence"]["agree"] and f["fence"]["source"] == "command 8"
    assert fence_cell(f) == ("inclusion 4 vertices, 2 exclusions, margin 2 m (command 8)")
    # a fence command clearing the fence: no fence, no distance
    put(m, "command", fence_command(9, None))
    put(m, "vehicles/0/ack", ack(0, 9, True))
    put(m, "vehicles/1/ack", ack(1, 9, True))
    s = snap(m)
    assert fence_cell(s["formations"][0]) == "no fence (command 9)"
    assert s["vehicles"][0]["fence"] is None


def test_the_table_shows_the_fence_column_and_the_clearance() -> None:
    m = FleetModel(F, fleet_formations={0: "a"}, fleet_fence=(SQUARE, True))
    put(m, "vehicles/0/state", state(0, (10.0, 0.0, -10.0)))
    console = Console(width=400, record=True)
    console.print(render_screen(snap(m)))
    text = console.export_text()
    assert "fence clr m" in text and "+20.0" in text
    assert "inclusion 4 vertices, 0 exclusions, margin 1 m (fleet file, from_px4: PX4's plan " \
           "at setup not on the bus)" in text


def test_the_monitors_config_reads_the_fleet_files_fence(tmp_path: Path) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(EXAMPLE.read_text() + """
[fence]
inclusion_ne_m = [[-20.0, -20.0], [-20.0, 60.0], [120.0, 60.0], [120.0, -20.0]]
""")
    defaults = fleet_defaults(Namespace(config=str(path)))
    assert defaults["fence"] == (SQUARE, False)
    assert fleet_defaults(Namespace(config=str(EXAMPLE)))["fence"] == (None, False)
