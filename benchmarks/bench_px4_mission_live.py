"""Benchmark: a mission uploaded from a ground station to vehicle 0 in flight is flown by its
formation, which then lands (issue 21's third target).

Two vehicles (emulator with its GCS links, real companions, secured bus) fly with
``[mission] source = "px4"``. Once they fly, a pymavlink ground station on vehicle 0's GCS link
uploads a mission with a DO_JUMP, which the leader (vehicle 0, the lowest id) refuses with a
STATUSTEXT, then 4 NAV_WAYPOINTs and a NAV_LAND. The leader publishes it as the formation's
``route`` command (``companion.px4mission``), both members fly it and land.

Run:
  .venv/bin/python benchmarks/bench_px4_mission_live.py [--out DIR]

Prints the ground station's MISSION_ACKs and STATUSTEXTs, the leader's published commands and
every member's answer, each member's closest distance to its slot at every waypoint, the time
from the upload's MISSION_ACK to the command's effective time and to the first state of the
new route, collisions, wall time and the load average. Exit 1 if the target is missed.
``tests/companion/test_px4mission_live.py`` flies the short part of it (the refusal, the
route accepted and switched to) with the same ground station.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.scenario import load_scenario  # noqa: E402
from sim.ports import free_udp_block  # noqa: E402
from sim.runner import LiveRun, RunOptions  # noqa: E402

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

RADIUS_M = 1.5
ORIGIN = (47.397742, 8.545594)
ALT_M = 5.0
#: The formation's reference point (the centroid of the targets) flies to these (north, east).
WAYPOINTS_NE = [(8.0, 0.0), (8.0, 8.0), (2.0, 8.0), (2.0, 2.0)]
SLOTS = {0: (0.0, -3.0), 1: (0.0, 3.0)}


def scenario_text(duration_s: float) -> str:
    return f"""
[scenario]
name = "px4_mission_live"
duration_s = {duration_s}
dt_s = 0.05
comm_delay_s = 0.1
arrival_radius_m = {RADIUS_M}
seed = 1

[limits]
v_max = 6.0
accel_max = [3.0, 3.0, 3.0]
detection_range_m = 200.0

[[vehicles]]
id = 0
start = [0.0, -3.0, -{ALT_M}]
target = [2.0, -3.0, -{ALT_M}]

[[vehicles]]
id = 1
start = [0.0, 3.0, -{ALT_M}]
target = [2.0, 3.0, -{ALT_M}]
"""


class GcsRun(LiveRun):
    """A flight whose emulator opens its GCS links (``fleet-sim run`` flies without)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.gcs_bind_base = free_udp_block(len(self.ids))
        self.gcs_remote = free_udp_block(1)

    def command(self, name: str, argv: list[str]) -> list[str]:
        if name == "emulator":
            i = argv.index("--no-gcs")
            argv = [*argv[:i], "--gcs-bind-base", str(self.gcs_bind_base), "--gcs-remote-port",
                    str(self.gcs_remote), *argv[i + 1:]]
        return argv


def degE7(north_m: float, east_m: float) -> tuple[int, int]:
    """Latitude and longitude (degE7) of a point of the fleet frame (its equirectangular map)."""
    lat = ORIGIN[0] + math.degrees(north_m / 6371000.0)
    lon = ORIGIN[1] + math.degrees(east_m / (6371000.0 * math.cos(math.radians(ORIGIN[0]))))
    return round(lat * 1e7), round(lon * 1e7)


class GroundStation:
    """pymavlink on vehicle 0's GCS link (system 245): uploads the two missions, keeps every
    STATUSTEXT (the companion's come with MAVSDK's ids, forwarded by PX4)."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.texts: list[str] = []
        self.acks: list[int] = []
        self.error: BaseException | None = None
        self.uploaded_s: float | None = None
        self.thread: threading.Thread | None = None

    def start(self, run: LiveRun) -> None:
        self.thread = threading.Thread(target=self._fly, daemon=True)
        self.thread.start()

    def _recv(self, conn: Any, types: set[str], timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            m = conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            elif m.get_srcSystem() != 1:
                continue
            if m.get_type() in types:
                return m
        return None

    def _upload(self, conn: Any, items: list[tuple[int, int, int, int, float]]) -> None:
        """MISSION_COUNT, then each MISSION_ITEM_INT PX4 asks for: (frame, command, x, y, z)."""
        conn.mav.mission_count_send(1, 1, len(items), 0)
        while (r := self._recv(conn, {"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"},
                               3.0)) is not None and r.get_type() != "MISSION_ACK":
            frame, command, x, y, z = items[r.seq]
            conn.mav.mission_item_int_send(1, 1, r.seq, frame, command, 0, 1, 0.0, 0.0, 0.0,
                                           math.nan, x, y, z, 0)
        assert r is not None, "no MISSION_ACK"
        self.acks.append(r.type)

    def _fly(self) -> None:
        try:
            conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=245,
                                              source_component=190, dialect="common")
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # the link locks onto this ground station
            assert self._recv(conn, {"HEARTBEAT"}, 5.0) is not None, "no HEARTBEAT"
            at = [(6, 16, *degE7(n, e), ALT_M) for n, e in WAYPOINTS_NE]  # above home
            self._upload(conn, [at[0], at[1], (2, 177, 0, 0, 0.0)])  # a DO_JUMP: refused
            refused = self._recv(conn, {"STATUSTEXT"}, 5.0)
            assert refused is not None and "refused" in refused.text, self.texts
            self._upload(conn, [*at, (6, 21, 0, 0, 0.0)])  # then land where it is
            self.uploaded_s = time.time()
            self._recv(conn, {"NEVER"}, 4.0)  # keep the STATUSTEXTs that follow
            conn.close()
        except BaseException as exc:  # noqa: BLE001  reported by the caller
            self.error = exc


def fly(out: Path, duration_s: float) -> tuple[GcsRun, GroundStation, dict[str, Any], float]:
    """One flight: the ground station starts at the mission go."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario_in.toml").write_text(scenario_text(duration_s))
    scenario = load_scenario(out / "scenario_in.toml")
    run = GcsRun(scenario, out / "run", RunOptions(hear_vehicles=True,
                                                   mission={"source": "px4"}))
    gcs = GroundStation(run.gcs_bind_base)
    run.opt.schedule.append((0.2, gcs.start))
    started = time.monotonic()
    live = run.run()
    wall_s = time.monotonic() - started
    if gcs.thread is not None:
        gcs.thread.join(timeout=10.0)
    return run, gcs, live, wall_s


def published(run: GcsRun) -> list[dict[str, Any]]:
    """The leader's ``px4_mission_published`` log lines."""
    log = (run.out_dir / "logs" / "companion_0.log").read_text()
    return [json.loads(line) for line in log.splitlines() if "px4_mission_published" in line]


def closest(run: GcsRun, seq: int) -> dict[int, list[float | None]]:
    """Each member's closest distance to its slot at each waypoint of route ``seq``."""
    found: dict[int, list[float | None]] = {}
    for v in (0, 1):
        found[v] = []
        for k, (n, e) in enumerate(WAYPOINTS_NE):
            goal = (n + SLOTS[v][0], e + SLOTS[v][1], -ALT_M)
            at = [s for s in run.states if s.id == v and s.route_id == seq and s.waypoint == k]
            found[v].append(round(min(math.dist(s.position_ned_m, goal) for s in at), 2)
                            if at else None)
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    import _header  # benchmarks/_header.py: the run's command, commit, machine, load

    header = _header.start()
    out = args.out or Path(tempfile.mkdtemp(prefix="px4mission_"))
    run, gcs, live, wall_s = fly(out, 22.0)
    sent = published(run)
    print(f"ground station: error {gcs.error!r}; MISSION_ACK results {gcs.acks}")
    print(f"STATUSTEXT at the ground station: {gcs.texts}")
    for p in sent:
        print(f"published {p['action']} (seq {p['seq']}, {p['waypoints']} waypoints): "
              + "; ".join(p["answers"]))
    ok = gcs.error is None and [p["action"] for p in sent] == ["route", "land"] and all(
        p["accepted"] == [0, 1] for p in sent)
    if sent:
        seq = sent[0]["seq"]
        gaps = closest(run, seq)
        print(f"closest to each waypoint's slot (m), acceptance radius {RADIUS_M}: {gaps}")
        ok &= all(g is not None and g <= RADIUS_M for row in gaps.values() for g in row)
        first = min((s.t_meas_s for s in run.states if s.route_id == seq), default=None)
        if gcs.uploaded_s is not None and first is not None:
            print(f"upload's MISSION_ACK -> the route command sent: "
                  f"{seq / 1e6 - gcs.uploaded_s:.2f} s; -> the first state on the route: "
                  f"{first - gcs.uploaded_s:.2f} s")
        before = [s for s in run.states if s.route_id == 0]
        print(f"before the mission: {len(before)} states, statuses "
              f"{sorted({s.status for s in before})} (the refused mission changed nothing)")
        ok &= all(s.status != "landing" for s in before)
    ends = {v: [s.status for s in run.states if s.id == v][-1:] for v in (0, 1)}
    print(f"last status: {ends}; collisions {live['collisions']}")
    ok &= live["collisions"] == 0 and all(e and e[0] in ("landing", "stopped")
                                          for e in ends.values())
    print(f"wall {wall_s:.1f} s; load average {os.getloadavg()[0]:.1f}; out {out}")
    print("TARGET MET" if ok else "TARGET MISSED")
    header.finish()
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
