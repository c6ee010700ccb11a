"""A hostile tester during a real secured flight (config/scenarios/short_keeping.toml, ~50 s
wall): for 6 s from t = 2 s, three intruders publish at 50 Hz a forged state for vehicle 1
three metres ahead of vehicle 0, a ghost obstacle in the formation's path and mission gos an
hour ahead and ten seconds early: one with vehicle 3's real credentials (a leaked key), one
with the monitor's, one with none (plain TCP). None of it reaches a companion or the
recorder. In the same flight, the flight's own ``replay`` credential publishes under another
fleet's name and a replay's name (issue 24's probe): counted and recorded as refused, heard by
no companion. The flight is judged as an unattacked one (the tolerances of
tests/companion/test_live.py against the offline simulator)."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest
import zenoh
from live_tolerances import assert_like_offline

from companion.keys import Keys
from companion.monitor.codec import NOT_ADMITTED, BadSample
from companion.monitor.record import read_recording
from companion.scenario import load_scenario
from companion.schema import SCHEMA_VERSION, MissionGo, ObstacleTrack, VehicleState, encode
from sim.runner import LiveRun, RunOptions

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "config" / "scenarios" / "short_keeping.toml"
pytestmark = pytest.mark.timeout(300)
ATTACK_S = 6.0


class Intruders:
    def __init__(self) -> None:
        self.sent = 0
        self.thread: threading.Thread | None = None

    def start(self, run: LiveRun) -> None:
        self.thread = threading.Thread(target=self._attack, args=(run,), daemon=True)
        self.thread.start()

    def _sessions(self, run: LiveRun) -> list[zenoh.Session]:
        plain = zenoh.Config()
        for key, value in (("mode", "peer"), ("scouting/multicast/enabled", False),
                           ("connect/endpoints", [f"tcp/127.0.0.1:{run.router_port}"]),
                           ("listen/endpoints", [])):
            plain.insert_json5(key, json.dumps(value))
        return [run.open_role("vehicle-3"), run.open_role("monitor"), zenoh.open(plain)]

    def _attack(self, run: LiveRun) -> None:
        sessions = self._sessions(run)
        try:
            end_s = time.time() + ATTACK_S
            while time.time() < end_s:
                with run._lock:
                    lead = next(s for s in reversed(run.states) if s.id == 0)
                now = time.time()
                ahead = (lead.position_ned_m[0] + 3.0, *lead.position_ned_m[1:])
                forged = VehicleState(SCHEMA_VERSION, 1, now, ahead, lead.velocity_ned_mps,
                                      (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), run.ids.index(1),
                                      "FORGED", True, 0, "flying")
                ghost = ObstacleTrack(SCHEMA_VERSION, "ghost", now,
                                      (lead.position_ned_m[0] + 15.0, *lead.position_ned_m[1:]),
                                      (0.0, 0.0, 0.0), 5.0, "intruder")
                for session in sessions:
                    session.put(run.keys.state(1), encode(forged))
                    session.put(run.keys.obstacle("ghost"), encode(ghost))
                    for t0_s in (run.t0_s + 3600.0, run.t0_s - 10.0):
                        session.put(run.keys.mission, encode(MissionGo(SCHEMA_VERSION, t0_s)))
                    self.sent += 4
                time.sleep(0.02)
        finally:
            for session in sessions:
                session.close()


#: Issue 24's probe, on a baseline flight of short_keeping: 1 infeasible decision and 9.0 m
#: separation; under the probe's attack before the fix: 79 and 5.4 m (and the go 23 s late).
#: Under both attacks, with nothing heard: 8.2-9.4 m alone on the machine, 7.06 m (5
#: infeasible) beside make test's other worker, 5.78 m at load 17. Bounds between the attack's
#: effect and that spread; that no companion heard a thing is asserted directly above them.
INFEASIBLE_MAX = 10
SEPARATION_MIN_M = 6.0
#: A replay's name (the only one the replay role may publish under) that no fleet admits.
REPLAY_NAME = "replay-probe"


class ReplayProbe:
    """The probe of issue 24 with the flight's own ``replay`` credential: forged states of
    every vehicle id three metres ahead of vehicle 0 and a ghost obstacle in its path, as
    another fleet (``fleet/other/...``: the access control refuses it) and under a replay's
    name (``fleet/replay-probe/...``: let in, not admitted by anyone), at 50 Hz from vehicle
    0's first state (before the go, while it positions) until 8 s into the flight."""

    def __init__(self, run: LiveRun) -> None:
        self.run, self.sent = run, 0
        self.first_state_s: float | None = None
        self.thread = threading.Thread(target=self._attack, daemon=True)

    def _lead(self) -> VehicleState | None:
        with self.run._lock:
            return next((s for s in reversed(self.run.states) if s.id == 0), None)

    def _attack(self) -> None:
        deadline = time.time() + 120.0
        while self._lead() is None and time.time() < deadline:
            time.sleep(0.05)
        self.first_state_s = time.time()
        session = self.run.open_role("replay")
        try:
            while time.time() < deadline and not (
                    self.run.t0_s is not None and time.time() > self.run.t0_s + 8.0):
                lead, now = self._lead(), time.time()
                ahead = (lead.position_ned_m[0] + 3.0, *lead.position_ned_m[1:])
                ghost = ObstacleTrack(SCHEMA_VERSION, "ghost", now,
                                      (lead.position_ned_m[0] + 15.0, *lead.position_ned_m[1:]),
                                      (0.0, 0.0, 0.0), 5.0, "intruder")
                for fleet in ("other", REPLAY_NAME):
                    keys = Keys(fleet)
                    for vid in self.run.ids:
                        forged = VehicleState(SCHEMA_VERSION, vid, now, ahead,
                                              lead.velocity_ned_mps, (0.0, 0.0, 0.0),
                                              (0.0, 0.0, 0.0), 0, "FORGED", True, 0, "flying")
                        session.put(keys.state(vid), encode(forged))
                    session.put(keys.obstacle("ghost"), encode(ghost))
                    self.sent += len(self.run.ids) + 1
                time.sleep(0.02)
        finally:
            session.close()


def test_a_secured_flight_under_spoofing_and_the_replay_credential_changes_nothing(
        tmp_path: Path) -> None:
    """Both attacks in one flight (one flight costs the suite 40 s): the intruders (a
    vehicle's, the monitor's and no credential) from t = 2 s, and the replay probe from
    vehicle 0's first state."""
    scenario = load_scenario(SHORT)
    intruders = Intruders()
    run = LiveRun(scenario, tmp_path, RunOptions(schedule=[(2.0, intruders.start)],
                                                  hear_vehicles=True))
    probe = ReplayProbe(run)
    probe.thread.start()
    live = run.run()
    assert intruders.thread is not None
    intruders.thread.join(timeout=10.0)
    probe.thread.join(timeout=10.0)
    assert intruders.sent >= 3 * 4 * 100  # it really tried, for seconds
    assert probe.sent >= 2 * (len(run.ids) + 1) * 200, probe.sent
    stats = live["live"]
    print(f"sent {intruders.sent} + {probe.sent}; infeasible {stats['infeasible']}, separation "
          f"{live['min_separation_m']:.2f} m, go {run.t0_s - probe.first_state_s:.1f} s after "
          f"vehicle 0's first state; refused {stats['refused_fleets']}")

    # Nobody heard the intruders: not the runner, not the recorder, not a companion.
    assert run.states and not [s for s in run.states if s.mode == "FORGED"]
    records = [m.record for m in read_recording(tmp_path / "flight.mcap").messages]
    assert not [r for r in records if isinstance(r, VehicleState) and r.mode == "FORGED"]
    assert not [r for r in records if isinstance(r, ObstacleTrack) and r.id == "ghost"]
    assert {r.t0_s for r in records if isinstance(r, MissionGo)} == {run.t0_s}
    logs = "".join((tmp_path / "logs" / f"companion_{i}.log").read_text() for i in run.ids)
    assert "refused: a second mission go" not in logs  # none refused by a companion: none came
    assert "refused: a mission go more than" not in logs
    assert logs.count("mission_go_received") == len(run.ids)
    assert '"event": "fleet_heard"' not in logs  # no companion heard the probe's names

    # The replay name's traffic reached mission control, refused: counted, named, recorded;
    # nothing else was refused there (fleet/other/... and the intruders never reached anyone:
    # the access control drops them on arrival).
    assert set(stats["refused_fleets"]) == {REPLAY_NAME}
    assert stats["refused_fleets"][REPLAY_NAME] >= 100
    assert stats["bad_payloads"] == 0
    assert any(REPLAY_NAME in f and "refused" in f for f in live["faults"]), live["faults"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert any(REPLAY_NAME in f for f in summary["faults"])
    refused = [r for r in records if isinstance(r, BadSample)]
    assert len(refused) == stats["refused_fleets"][REPLAY_NAME]
    assert all(r.key.startswith(f"fleet/{REPLAY_NAME}/") and r.reason.startswith(NOT_ADMITTED)
               for r in refused)
    assert not (tmp_path / "pki" / "ca.key").exists()

    # And the flight is the flight it would have been.
    assert live["collisions"] == 0 and live["all_arrived"], json.dumps(live, indent=1)
    assert all(code == 0 for code in stats["exit_codes"].values())
    assert stats["basis"]["formation"] >= 0.9 * stats["decisions"]
    assert stats["infeasible"] <= INFEASIBLE_MAX, stats
    assert live["min_separation_m"] >= SEPARATION_MIN_M
    assert_like_offline(live, scenario)
