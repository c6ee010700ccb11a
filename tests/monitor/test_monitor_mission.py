"""Each formation's mission as the monitor shows it (no bus): the waypoint as "i of n" and
where n comes from, the ETA rule, the last command with every member's answer; the table's
cells; and ``fleet-sim report``'s list of commands and answers from a recording."""

from __future__ import annotations

import json

import pytest

from companion.monitor.model import MIN_CLOSING_MPS, FleetModel
from companion.monitor.table import render_screen
from companion.schema import SCHEMA_VERSION, CommandAck, MissionCommand, MissionGo, VehicleState, encode

F = "m"
T = 1000.0


def state(vid: int, pos=(0.0, 0.0, -10.0), vel=(2.0, 0.0, 0.0), target=(100.0, 0.0, -10.0),
          route_id: int = 0, waypoint: int = 0, status: str = "flying", formation: str = "a",
          t: float = T) -> bytes:
    return encode(VehicleState(SCHEMA_VERSION, vid, t, pos, vel, (0.0, 0.0, 0.0), target, vid,
                               "OFFBOARD", True, 0, status, formation, route_id=route_id,
                               waypoint=waypoint))


def command(seq: int, action: str = "hold", formations: tuple[str, ...] = (), waypoints=(),
            slots=()) -> bytes:
    return encode(MissionCommand(SCHEMA_VERSION, seq, action, T, formations, T,
                                 waypoints=tuple(waypoints), slots=tuple(slots)))


def ack(vid: int, seq: int, ok: bool, reason: str, action: str = "hold") -> bytes:
    return encode(CommandAck(SCHEMA_VERSION, vid, seq, action, ok, reason, T, "flying"))


def put(m: FleetModel, key: str, data: bytes, recv_s: float = T) -> None:
    m.on_sample(f"fleet/{F}/{key}", data, recv_s)


def formation(m: FleetModel, name: str = "a", now: float = T + 0.1) -> dict:
    snap = m.snapshot(now)
    json.dumps(snap, allow_nan=False)  # strict JSON: no inf/NaN anywhere
    return next(f for f in snap["formations"] if f["name"] == name)


# ---- ETA -----------------------------------------------------------------------------------
def test_eta_is_the_members_mean_distance_to_their_targets_over_the_closing_speed():
    m = FleetModel(F)
    # Slots (0, -5) and (0, +5) around the reference point (100, 0): the mean target is the
    # reference point, 100 m north of the members' centre. Flying 3 m/s north and 4 east,
    # they close at 3 m/s (the velocity's component along the gap): 100 m / 3 m/s.
    put(m, "vehicles/0/state", state(0, (0.0, -5.0, -10.0), (3.0, 4.0, 0.0), (100.0, -5.0, -10.0)))
    put(m, "vehicles/1/state", state(1, (0.0, 5.0, -10.0), (3.0, 4.0, 0.0), (100.0, 5.0, -10.0)))
    eta = formation(m)["eta"]
    assert eta == {"s": pytest.approx(33.3), "distance_m": 100.0, "closing_mps": 3.0, "why": None}


def test_members_are_moved_to_the_newest_measurement_time_before_averaging():
    m = FleetModel(F)
    put(m, "vehicles/0/state", state(0, (0.0, 0.0, -10.0), t=T))
    put(m, "vehicles/1/state", state(1, (-1.0, 0.0, -10.0), t=T - 0.5))  # 2 m/s: at 0 by T
    assert formation(m)["eta"]["distance_m"] == 100.0


def test_no_eta_while_holding_before_the_go_or_not_closing_and_zero_at_the_waypoint():
    m = FleetModel(F)
    put(m, "vehicles/0/state", state(0, status="holding"))
    put(m, "vehicles/1/state", state(1))
    eta = formation(m)["eta"]
    assert eta["s"] is None and "holding" in eta["why"]

    m = FleetModel(F)
    put(m, "vehicles/0/state", state(0, status="ready"))
    assert formation(m)["eta"]["s"] is None

    m = FleetModel(F)  # moving away, then barely closing: no number
    put(m, "vehicles/0/state", state(0, vel=(-2.0, 0.0, 0.0)))
    eta = formation(m)["eta"]
    assert eta["s"] is None and eta["closing_mps"] == -2.0 and "not closing" in eta["why"]
    put(m, "vehicles/0/state", state(0, vel=(MIN_CLOSING_MPS * 0.9, 0.0, 0.0)))
    assert formation(m)["eta"]["s"] is None

    m = FleetModel(F)  # a member that arrived counts with the ones still flying
    put(m, "vehicles/0/state", state(0, pos=(100.0, 0.0, -10.0), vel=(0.0, 0.0, 0.0),
                                     status="arrived"))
    assert formation(m)["eta"] == {"s": 0.0, "distance_m": 0.0, "closing_mps": None,
                                   "why": "at the waypoint"}


def test_a_stale_member_is_left_out_of_the_eta_and_none_fresh_gives_none():
    m = FleetModel(F, stale_after_s=1.0)
    put(m, "vehicles/0/state", state(0, (0.0, 0.0, -10.0)), T)
    put(m, "vehicles/1/state", state(1, (50.0, 0.0, -10.0)), T - 5.0)  # silent 5 s: stale
    assert formation(m, now=T + 0.1)["eta"]["distance_m"] == 100.0
    assert formation(m, now=T + 3.0)["eta"] == {"s": None, "distance_m": None,
                                                "closing_mps": None, "why": "no fresh member state"}


# ---- i of n --------------------------------------------------------------------------------
def test_the_fleet_files_route_gives_n_and_without_it_n_is_unknown():
    m = FleetModel(F, planned_waypoints={"a": 3})
    put(m, "vehicles/0/state", state(0, waypoint=1))
    w = formation(m)["waypoint"]
    assert (w["i"], w["n"], w["agree"], w["route_id"]) == (2, 3, True, 0)
    m = FleetModel(F)  # no --config: the fleet file's route is not on the bus
    put(m, "vehicles/0/state", state(0, waypoint=1))
    assert formation(m)["waypoint"]["n"] is None
    m = FleetModel("other", planned_waypoints={"a": 3})  # another fleet's file says nothing
    m.on_sample("fleet/other/vehicles/0/state", state(0), T)
    assert formation(m)["waypoint"]["n"] == 3
    airspace = FleetModel(None, planned_waypoints={"a": 3})
    airspace.on_sample(f"fleet/{F}/vehicles/0/state", state(0), T)
    assert formation(airspace)["waypoint"]["n"] is None


def test_a_commands_route_id_names_its_route_goto_is_one_waypoint_unheard_is_unknown():
    m = FleetModel(F, planned_waypoints={"a": 3})
    put(m, "command", command(7, "route", ("a",), waypoints=[0.0] * 12))  # 2 rows of 6
    put(m, "vehicles/0/state", state(0, route_id=7, waypoint=0))
    assert formation(m)["waypoint"]["n"] == 2
    put(m, "command", command(8, "goto", ("a",)))
    put(m, "vehicles/0/state", state(0, route_id=8))
    assert formation(m)["waypoint"]["n"] == 1
    put(m, "vehicles/0/state", state(0, route_id=99))  # set by a command this monitor missed
    assert formation(m)["waypoint"]["n"] is None


def test_a_shape_keeps_the_rest_of_the_route_so_n_is_what_was_left():
    m = FleetModel(F, planned_waypoints={"a": 3})
    put(m, "vehicles/0/state", state(0, route_id=0, waypoint=1))  # at the second of three
    put(m, "command", command(9, "shape", ("a",), slots=[0.0, 0.0, 0.0]))
    put(m, "vehicles/0/state", state(0, route_id=9, waypoint=0))
    w = formation(m)["waypoint"]
    assert (w["i"], w["n"]) == (1, 2)
    # a shape whose previous route is not known here stays unknown
    m = FleetModel(F)
    put(m, "vehicles/0/state", state(0, route_id=0, waypoint=1))
    put(m, "command", command(9, "shape", ("a",), slots=[0.0, 0.0, 0.0]))
    put(m, "vehicles/0/state", state(0, route_id=9, waypoint=0))
    assert formation(m)["waypoint"]["n"] is None


def test_members_that_differ_show_the_most_and_say_so():
    m = FleetModel(F, planned_waypoints={"a": 3})
    put(m, "vehicles/0/state", state(0, waypoint=1))
    put(m, "vehicles/1/state", state(1, waypoint=1))
    put(m, "vehicles/2/state", state(2, waypoint=0))
    w = formation(m)["waypoint"]
    assert (w["i"], w["agree"]) == (2, False)
    assert w["members_at"] == [{"route_id": 0, "index": 0, "members": 1},
                               {"route_id": 0, "index": 1, "members": 2}]


# ---- last command --------------------------------------------------------------------------
def test_the_last_command_of_a_formation_with_every_members_answer():
    m = FleetModel(F, fleet_formations={0: "a", 1: "a", 2: "a", 3: "b"})
    put(m, "vehicles/0/state", state(0))
    put(m, "vehicles/1/state", state(1))
    put(m, "vehicles/3/state", state(3, formation="b"))
    put(m, "command", command(5, "hold"), T - 2.0)  # every formation
    put(m, "command", command(6, "land", ("a",)), T - 1.0)
    put(m, "vehicles/0/ack", ack(0, 6, True, "landing (PX4 Land)", "land"))
    put(m, "vehicles/1/ack", ack(1, 6, False, "still setting up", "land"))
    put(m, "vehicles/1/ack", ack(1, 6, True, "a second answer does not count", "land"))
    c = formation(m, "a", now=T + 0.5)["command"]
    assert (c["seq"], c["action"], c["formations"], c["age_s"], c["heard"]) == \
        (6, "land", ["a"], 1.5, True)
    assert (c["accepted"], c["refused"], c["unanswered"]) == (1, 1, 1)
    assert c["answers"] == [
        {"id": 0, "accepted": True, "reason": "landing (PX4 Land)", "status": "flying"},
        {"id": 1, "accepted": False, "reason": "still setting up", "status": "flying"},
        {"id": 2, "accepted": None, "reason": None, "status": None}]  # in the file, never heard
    b = formation(m, "b", now=T + 0.5)["command"]  # land named only a: b's last is the hold
    assert (b["seq"], b["action"], b["unanswered"]) == (5, "hold", 1)


def test_a_command_heard_only_by_its_answers_or_for_an_unknown_formation_is_shown():
    m = FleetModel(F)
    put(m, "vehicles/0/state", state(0))
    put(m, "vehicles/0/ack", ack(0, 11, False, "unknown formation 'zz'", "goto"))
    c = formation(m)["command"]
    assert (c["seq"], c["action"], c["heard"], c["formations"], c["refused"]) == \
        (11, "goto", False, None, 1)
    put(m, "command", command(11, "goto", ("zz",)))  # arriving late, it fills in what was said
    c = formation(m)["command"]
    assert (c["heard"], c["formations"]) == (True, ["zz"])


def test_commands_kept_are_bounded_and_an_ack_with_another_id_is_refused():
    m = FleetModel(F)
    put(m, "vehicles/0/state", state(0))
    for seq in range(1, 200):
        put(m, "command", command(seq))
    assert len(m.commands[F]) == 64 and min(m.commands[F]) == 136
    put(m, "command", command(3))  # older than every command kept: not kept
    assert 3 not in m.commands[F] and formation(m)["command"]["seq"] == 199
    put(m, "vehicles/1/ack", ack(0, 199, True, "ok"))
    assert m.errors[(f"fleet/{F}/vehicles/1/ack", "id does not match key")] == 1
    assert formation(m)["command"]["answers"][0]["accepted"] is None


def test_the_formations_table_shows_i_of_n_eta_and_refusals_and_dashes_for_unknowns():
    from rich.console import Console

    m = FleetModel(F, planned_waypoints={"a": 3}, fleet_formations={0: "a", 1: "a", 2: "b"})
    put(m, "vehicles/0/state", state(0, waypoint=1))
    put(m, "vehicles/1/state", state(1, waypoint=1, target=(100.0, 10.0, -10.0),
                                     pos=(0.0, 10.0, -10.0)))
    put(m, "vehicles/2/state", state(2, formation="b", route_id=42, status="holding"))
    put(m, "command", command(6, "land", ("a",)))
    put(m, "vehicles/0/ack", ack(0, 6, True, "landing", "land"))
    put(m, "vehicles/1/ack", ack(1, 6, False, "still setting up (takeoff)", "land"))
    console = Console(record=True, width=250)
    console.print(render_screen(m.snapshot(T + 0.5)))
    text = console.export_text()
    row_a = next(line for line in text.splitlines() if " a " in line and "of" in line)
    assert "2 of 3" in row_a and "50.0 s" in row_a and "land seq 6, 0.5 s ago" in row_a
    assert "accepted 0" in row_a and "REFUSED 1: still setting up (takeoff)" in row_a
    row_b = next(line for line in text.splitlines() if " b " in line and "of" in line)
    assert "1 of —" in row_b and "— (members holding" in row_b


# ---- fleet-sim report ----------------------------------------------------------------------
def test_report_lists_every_command_with_who_accepted_or_refused(tmp_path, capsys, monkeypatch):
    import sim.outputs
    from companion.monitor.record import Recorder
    from sim.cli import main

    monkeypatch.setattr(sim.outputs, "figures_available", lambda: False)  # 3 s of matplotlib
    from sim.report import recording_commands

    path = tmp_path / "flight.mcap"
    recorder = Recorder(path, F)
    ns = int(T * 1e9)
    recorder.record_sample(f"fleet/{F}/mission", encode(MissionGo(SCHEMA_VERSION, T)), ns)
    for k in range(5):  # 0, 1 in a; 2 in b; 2 s of flight
        for vid, name in ((0, "a"), (1, "a"), (2, "b")):
            recorder.record_sample(f"fleet/{F}/vehicles/{vid}/state", state(
                vid, pos=(float(k), 10.0 * vid, -10.0), formation=name, t=T + 0.5 * k),
                ns + k * 500_000_000)
    recorder.record_sample(f"fleet/{F}/command", command(6, "hold", ("a",)), ns + 1_000_000_000)
    recorder.record_sample(f"fleet/{F}/vehicles/0/ack", ack(0, 6, True, "holding"),
                           ns + 1_010_000_000)
    recorder.record_sample(f"fleet/{F}/vehicles/1/ack", ack(1, 6, False, "not flying"),
                           ns + 1_020_000_000)
    recorder.record_sample(f"fleet/{F}/command", command(7, "goto", ("zz",)), ns + 1_500_000_000)
    for vid in (0, 1, 2):  # an unknown formation: everyone answers
        recorder.record_sample(f"fleet/{F}/vehicles/{vid}/ack",
                               ack(vid, 7, False, "unknown formation 'zz'", "goto"),
                               ns + 1_510_000_000)
    recorder.record_sample(f"fleet/{F}/vehicles/2/ack", ack(2, 8, True, "holding"),
                           ns + 1_800_000_000)  # its command was not recorded
    recorder.close()

    from companion.monitor.record import read_recording

    listed = recording_commands(read_recording(path), T)
    assert [(c["t_s"], c["seq"], c["action"], c["heard"]) for c in listed] == [
        (1.0, 6, "hold", True), (1.5, 7, "goto", True), (1.8, 8, "hold", False)]
    hold = listed[0]
    assert hold["formations"] == ["a"] and hold["t_effective_s"] == 0.0
    assert [(a["vehicle"], a["accepted"], a["reason"]) for a in hold["answers"]] == [
        (0, True, "holding"), (1, False, "not flying")]
    assert hold["unanswered"] == []
    assert [a["vehicle"] for a in listed[1]["answers"]] == [0, 1, 2] and not listed[1]["unanswered"]
    assert listed[2]["formations"] is None and listed[2]["answers"][0]["vehicle"] == 2

    main(["report", str(path), "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert json.loads((tmp_path / "out" / "commands.json").read_text()) == listed
    assert "command at t = 1.0 s: hold seq 6 (formations: a): accepted 0; vehicle 1 REFUSED: " \
           "not flying" in out
    assert "t = 1.8 s: hold seq 8 (formations: ?) (the command itself not recorded): accepted 2" \
        in out
    assert set(json.loads((tmp_path / "out" / "summary.json").read_text())) >= {"collisions"}


def test_report_names_addressed_vehicles_whose_answer_the_recording_lacks(tmp_path):
    from companion.monitor.record import Recorder, read_recording
    from sim.report import command_line, recording_commands

    path = tmp_path / "flight.mcap"
    recorder = Recorder(path, F)
    recorder.record_sample(f"fleet/{F}/vehicles/0/state", state(0))
    recorder.record_sample(f"fleet/{F}/vehicles/1/state", state(1, formation="b"))
    recorder.record_sample(f"fleet/{F}/command", command(4, "land"))  # every formation
    recorder.close()
    (c,) = recording_commands(read_recording(path), None)
    assert c["unanswered"] == [0, 1] and c["answers"] == []
    assert command_line(c).endswith("(formations: all): no answer recorded from 0,1")


def test_the_fleet_file_gives_every_formations_route_length_and_members(tmp_path):
    import argparse

    from companion.monitor.cli import fleet_defaults

    path = tmp_path / "fleet.toml"
    path.write_text('[fleet]\nname = "f"\norigin = [47.4, 8.5, 488.0]\n'
                    '[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\ninsecure = true\n'
                    '[[vehicles]]\nid = 0\nformation = "a"\n[[vehicles]]\nid = 1\nformation = "a"\n'
                    '[[vehicles]]\nid = 2\ntarget = [10.0, 0.0, -10.0]\n'
                    '[[routes]]\nformation = "a"\nshape = [[0.0, -5.0, 0.0], [0.0, 5.0, 0.0]]\n'
                    '[[routes.waypoints]]\nned_m = [50.0, 0.0, -10.0]\n'
                    '[[routes.waypoints]]\nned_m = [100.0, 0.0, -10.0]\n')
    d = fleet_defaults(argparse.Namespace(config=str(path)))
    assert d["planned_waypoints"] == {"a": 2, "": 1}  # the unnamed one: its target, one leg
    assert d["fleet_formations"] == {0: "a", 1: "a", 2: ""}
