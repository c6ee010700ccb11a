"""Operator commands on a live secured flight (3 vehicles of short_keeping, emulator, real
processes), sent as ``companion mission --config OUT/fleet.toml`` sends them: go while flying
(refused by every vehicle, with the reason), hold, a replayed hold (refused: duplicate), a land
put with a vehicle's credential (dropped by the access control: no vehicle answers, nothing
changes), resume, goto (every target moved by the same offset), land. Every vehicle's answer
is checked, and the flight has no collision.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import msgspec
import pytest

from companion import cli
from companion.commands import Answer, Commander, new_seq
from companion.mission_cli import fleet_target, goto_offset, open_commander, send_command
from companion.scenario import load_scenario
from companion.schema import SCHEMA_VERSION, MissionCommand, encode
from sim.runner import LiveRun, RunOptions

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "config" / "scenarios" / "short_keeping.toml"
pytestmark = pytest.mark.timeout(240)


class Operator:
    """The schedule's operator: a thread that commands the flight and notes what it saw."""

    def __init__(self) -> None:
        self.thread: threading.Thread | None = None
        self.answers: dict[str, list[Answer]] = {}
        self.statuses: dict[str, dict[int, str]] = {}
        self.cli_codes: dict[str, int] = {}
        self.targets: dict[int, tuple[float, float, float]] = {}
        self.offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.error: BaseException | None = None

    def start(self, run: LiveRun) -> None:
        self.thread = threading.Thread(target=self._fly, args=(run,), daemon=True)
        self.thread.start()

    def _status(self, run: LiveRun) -> dict[int, str]:
        with run._lock:
            latest = {s.id: s.status for s in run.states}
        return latest

    def _fly(self, run: LiveRun) -> None:
        try:
            self._commands(run)
        except BaseException as exc:  # noqa: BLE001  reported by the test
            self.error = exc

    def _commands(self, run: LiveRun) -> None:
        config = ["--config", str(run.fleet_file)]
        self.cli_codes["go"] = cli.main(["mission", "go", *config])
        self.cli_codes["unknown"] = cli.main(["mission", "hold", *config, "--formation", "nope"])
        commander = open_commander(fleet_target(run.fleet_file))
        try:
            self.answers["go"] = send_command(commander, "go", [])[1]
            hold, self.answers["hold"] = send_command(commander, "hold", [])
            time.sleep(2.5)
            self.statuses["hold"] = self._status(run)
            # The same bytes again: a replay.
            listener = Commander(commander.session, commander.keys, commander.fleet_formations)
            commander.session.put(commander.keys.command, encode(hold))
            self.answers["replay"] = listener.answers(hold)
            listener.close()
            # A land with a vehicle's credential: the access control drops it.
            forged = MissionCommand(SCHEMA_VERSION, new_seq(), "land", time.time() + 0.3, (),
                                    time.time())
            intruder = run.open_role("vehicle-0")
            try:
                intruder.put(commander.keys.command, encode(forged))
                self.answers["forged"] = commander.answers(forged)
            finally:
                intruder.close()
            self.statuses["forged"] = self._status(run)
            self.answers["resume"] = send_command(commander, "resume", [])[1]
            time.sleep(1.0)
            self.statuses["resume"] = self._status(run)
            target = fleet_target(run.fleet_file)
            centroid = [sum(t[k] for t in target.targets.values()) / 3 for k in range(3)]
            self.offset = goto_offset(target, [], [centroid[0], centroid[1] + 10.0, -12.0])
            self.answers["goto"] = send_command(commander, "goto", [],
                                                offset_ned_m=self.offset)[1]
            time.sleep(1.0)
            with run._lock:
                self.targets = {s.id: s.target_ned_m for s in run.states}
            self.answers["land"] = send_command(commander, "land", [])[1]
            time.sleep(1.5)
            self.statuses["land"] = self._status(run)
        finally:
            commander.close()
            commander.session.close()


def _verdicts(answers: list[Answer]) -> dict[int, tuple[bool, str] | None]:
    return {a.vehicle: None if a.ack is None else (a.ack.accepted, a.ack.reason) for a in answers}


def test_hold_resume_land_on_a_live_flight_every_vehicle_answers(tmp_path: Path) -> None:
    started = time.monotonic()
    scenario = load_scenario(SHORT)
    scenario = msgspec.structs.replace(
        scenario, vehicles=scenario.vehicles[:3],
        scenario=msgspec.structs.replace(scenario.scenario, duration_s=16.0))
    operator = Operator()
    run = LiveRun(scenario, tmp_path, RunOptions(schedule=[(1.0, operator.start)],
                                                  hear_vehicles=True))
    live = run.run()
    wall_s = time.monotonic() - started
    assert operator.thread is not None
    operator.thread.join(timeout=30.0)
    assert operator.error is None, repr(operator.error)
    ids = [0, 1, 2]
    a = {name: _verdicts(answers) for name, answers in operator.answers.items()}
    print(f"wall {wall_s:.1f} s; answers {json.dumps(a)}; statuses {operator.statuses}")

    assert operator.cli_codes == {"go": 1, "unknown": 2}
    assert sorted(a["go"]) == ids and all(v is not None and not v[0] and "already flying" in v[1]
                                          for v in a["go"].values())
    assert all(a["hold"][i] is not None and a["hold"][i][0] for i in ids), a["hold"]
    assert operator.statuses["hold"] == {i: "holding" for i in ids}
    assert all(v is not None and not v[0] and "duplicate" in v[1] for v in a["replay"].values())
    assert a["forged"] == {i: None for i in ids}  # never reached a companion
    assert operator.statuses["forged"] == {i: "holding" for i in ids}  # and changed nothing
    assert all(a["resume"][i] is not None and a["resume"][i][0] for i in ids), a["resume"]
    assert set(operator.statuses["resume"].values()) <= {"flying", "arrived"}
    assert all(a["goto"][i] is not None and a["goto"][i][0] for i in ids), a["goto"]
    file_targets = {v.id: v.target for v in scenario.vehicles}
    assert operator.offset == pytest.approx((0.0, 10.0, -2.0))
    for i in ids:  # the shape is kept: every target moved by the same offset
        moved = [file_targets[i][k] + operator.offset[k] for k in range(3)]
        assert operator.targets[i] == pytest.approx(moved), (i, operator.targets[i])
    # Holding: it braked and stayed at the hold point (the stopping point at the switch).
    ends = {}
    for i in ids:
        held = [s for s in run.states if s.id == i and s.status == "holding"]
        speed_at_switch = math.hypot(*held[0].velocity_ned_mps)
        ends[i] = (round(speed_at_switch, 2),
                   round(max(math.dist(s.position_ned_m, s.target_ned_m) for s in held), 2),
                   round(math.dist(held[-1].position_ned_m, held[-1].target_ned_m), 2),
                   round(math.hypot(*held[-1].velocity_ned_mps), 2))
    print(f"hold (speed at the switch, farthest, last distance, last speed): {ends}")
    # The hold point is the stopping point at the switch, so the farthest is the distance at
    # the switch, within the braking distance and PX4's lag; the last is near the point, near
    # rest: 0.01 m off at 0.13-0.15 of the speed at the switch on an idle machine, 0.49 m at
    # 0.28 of it at load 17. The old hold point (the position at the switch) swung through it:
    # 4.4-5.7 m/s at the switch, 1.1-4.2 m off at 2.7-4.9 m/s at the end.
    for i, (v, farthest, last, last_speed) in ends.items():
        braking_m = v * v / (2 * scenario.limits.accel_max[0]) + v * 0.5  # + PX4's lag
        assert farthest <= 2.0 * braking_m, (i, ends[i])
        assert last <= 0.5 * farthest and last_speed <= 0.5 * v, (i, ends[i])
    assert all(a["land"][i] is not None and a["land"][i][0] for i in ids), a["land"]
    assert operator.statuses["land"] == {i: "landing" for i in ids}
    assert live["collisions"] == 0, json.dumps(live, indent=1)
    assert live["live"]["go_answers"] == {str(i): "accepted: the mission starts at the "
                                          "effective time" for i in ids}
    logs = "".join((tmp_path / "logs" / f"companion_{i}.log").read_text() for i in ids)
    # the two gos (CLI, API) and the replay; never the forgery
    assert logs.count("command_refused") == 3 * len(ids)
