"""A geofence uploaded to PX4 in flight, live (emulator with its GCS link, a real companion,
secured bus; docs/geofence.md): one vehicle with ``[fence] from_px4 = true`` flies; a pymavlink
ground station on its GCS link uploads a geofence plan whose inclusion zone excludes the
vehicle (refused: a STATUSTEXT comes back, nothing is published, the fence in force stays),
then a wider one with an exclusion circle, which the companion, its formation's leader,
publishes as the formation's ``fence`` command, accepts and flies from the effective tick."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from companion.scenario import load_scenario
from sim.runner import RunOptions

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(90)

SCENARIO = """
[scenario]
name = "fence_live"
duration_s = 7.0
dt_s = 0.05
comm_delay_s = 0.1
arrival_radius_m = 1.5
seed = 1

[limits]
v_max = 4.0
accel_max = [3.0, 3.0, 3.0]

[[vehicles]]
id = 0
start = [0.0, 0.0, -5.0]
target = [20.0, 0.0, -5.0]

[fence]
inclusion_ne_m = [[-20.0, -20.0], [-20.0, 20.0], [40.0, 20.0], [40.0, -20.0]]
from_px4 = true
"""
#: (north, east) corners: far north of the vehicle, then around it and its target.
ELSEWHERE = [(200.0, -20.0), (200.0, 20.0), (260.0, 20.0), (260.0, -20.0)]
WIDE = [(-50.0, -50.0), (-50.0, 50.0), (100.0, 50.0), (100.0, -50.0)]
CIRCLE = (10.0, 30.0, 5.0)  # north, east, radius: off the vehicle's path


def _bench():  # type: ignore[no-untyped-def]
    path = ROOT / "benchmarks" / "bench_px4_mission_live.py"
    spec = importlib.util.spec_from_file_location("bench_px4_mission_live", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _fence_items(bench: Any, corners: list[tuple[float, float]],
                 circle: tuple[float, float, float] | None = None) -> list[tuple[int, float, int, int]]:
    """Geofence plan items (command, param1, lat, lon degE7): a polygon, then a circle."""
    items = [(5001, float(len(corners)), *bench.degE7(n, e)) for n, e in corners]
    if circle is not None:
        items.append((5004, circle[2], *bench.degE7(circle[0], circle[1])))
    return items


def _fence_station(bench: Any) -> Any:
    class FenceStation(bench.GroundStation):
        """Uploads the two geofence plans (mission type 1) and keeps every STATUSTEXT."""

        def _upload_fence(self, conn: Any, items: list[tuple[int, float, int, int]]) -> None:
            conn.mav.mission_count_send(1, 1, len(items), 1)
            while (r := self._recv(conn, {"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"},
                                   3.0)) is not None and r.get_type() != "MISSION_ACK":
                command, p1, x, y = items[r.seq]
                conn.mav.mission_item_int_send(1, 1, r.seq, 5, command, 0, 1, p1, 0.0, 0.0, 0.0,
                                               x, y, 0.0, 1)
            assert r is not None, "no MISSION_ACK"
            self.acks.append(r.type)

        def _wait_text(self, conn: Any, start: str, timeout_s: float) -> bool:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                if any(t.startswith(start) for t in self.texts):
                    return True
                self._recv(conn, {"NEVER"}, 0.2)
            return False

        def _fly(self) -> None:
            from pymavlink import mavutil

            try:
                conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}",
                                                  source_system=245, source_component=190,
                                                  dialect="common")
                conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                assert self._recv(conn, {"HEARTBEAT"}, 5.0) is not None, "no HEARTBEAT"
                self._upload_fence(conn, _fence_items(bench, ELSEWHERE))
                assert self._wait_text(conn, "Fence refused", 4.0), self.texts
                self._upload_fence(conn, _fence_items(bench, WIDE, CIRCLE))
                self.uploaded_s = time.time()
                self._wait_text(conn, "Fence: ", 5.0)
                conn.close()
            except BaseException as exc:  # noqa: BLE001  reported by the test
                self.error = exc

    return FenceStation


def test_a_fence_uploaded_in_flight_is_refused_when_it_excludes_the_vehicle_then_taken(
        tmp_path: Path) -> None:
    bench = _bench()
    (tmp_path / "scenario_in.toml").write_text(SCENARIO)
    run = bench.GcsRun(load_scenario(tmp_path / "scenario_in.toml"), tmp_path / "run",
                       RunOptions(hear_vehicles=True))
    gcs = _fence_station(bench)(run.gcs_bind_base)
    run.opt.schedule.append((0.2, gcs.start))
    started = time.monotonic()
    live = run.run()
    wall_s = time.monotonic() - started
    if gcs.thread is not None:
        gcs.thread.join(timeout=10.0)
    log = [json.loads(line) for line in
           (run.out_dir / "logs" / "companion_0.log").read_text().splitlines()]
    events = [e for e in log if e.get("event", e.get("msg")) in (
        "fence", "fence_refused", "fence_published", "command_accepted")]
    print(f"wall {wall_s:.1f} s; GCS acks {gcs.acks}; STATUSTEXT {gcs.texts}; events {events}")
    assert gcs.error is None, repr(gcs.error)
    assert gcs.acks == [0, 0]  # PX4 stores both plans; the companion refuses the first
    refused = [t for t in gcs.texts if t.startswith("Fence refused: ")]
    assert refused and refused[0].startswith("Fence refused: vehicle 0 would be 19"), gcs.texts
    assert "Fence: 2 zones, margin 1 m, 1 took it" in gcs.texts, gcs.texts
    published = [e for e in log if "fence_published" in json.dumps(e)]
    assert len(published) == 1 and published[0]["accepted"] == [0], published
    seq = published[0]["seq"]
    taken = [e for e in log if "fence" == _name(e) and e.get("source") == f"command {seq}"]
    assert len(taken) == 1 and taken[0]["zones"] == 2, taken
    # the refusal changed nothing: only the setup's fleet-file fence was flown before it
    assert [e.get("source") for e in log if _name(e) == "fence"] == [f"command {seq}"]
    states = [s for s in run.states if s.id == 0]
    assert states and max(s.t_meas_s for s in states) > seq / 1e6 + 1.5  # flew on after it
    assert all(math.isfinite(x) for s in states for x in s.position_ned_m)
    assert live["collisions"] == 0


def _name(e: dict[str, Any]) -> str:
    return str(e.get("event", e.get("msg", "")))
