"""The fleet model alone (no bus): alarms, health, garbage counting, the snapshot's fields."""

from __future__ import annotations

import json

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.monitor import codec
from companion.monitor.model import FleetModel
from companion.schema import SCHEMA_VERSION, DecisionMsg, MissionGo, ObstacleTrack, VehicleState, encode

F = "m"
T = 1000.0


def state(vid: int, pos: tuple[float, float, float], t: float = T, status: str = "flying",
          formation: str = "") -> bytes:
    return encode(VehicleState(SCHEMA_VERSION, vid, t, pos, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                               (100.0, 0.0, -10.0), vid, "OFFBOARD", True, 0, status, formation))


def decision(vid: int, feasible: bool = True, t: float = T) -> bytes:
    return encode(DecisionMsg(SCHEMA_VERSION, vid, t, (0.0, 0.0, 0.0), feasible, 1, 2, 5, False,
                              "formation", (), float("inf"), 0.002, 0.003))


def obstacle(pos: tuple[float, float, float], radius_m: float = 5.0, t: float = T) -> bytes:
    return encode(ObstacleTrack(SCHEMA_VERSION, "rock", t, pos, (0.0, 0.0, 0.0), radius_m, "test"))


def rows(model: FleetModel, now: float) -> dict[int, dict]:
    return {v["id"]: v for v in model.snapshot(now)["vehicles"]}


def test_healthy_vehicle_row_has_every_field_and_no_alarm():
    m = FleetModel(F, d_safe_m=1.0)
    m.on_token(f"fleet/{F}/alive/0", True)
    m.on_token(f"fleet/{F}/alive/1", True)
    m.on_sample(f"fleet/{F}/vehicles/0/state", state(0, (0.0, 0.0, -10.0)), T)
    m.on_sample(f"fleet/{F}/vehicles/0/decision", decision(0), T)
    m.on_sample(f"fleet/{F}/vehicles/1/state", state(1, (10.0, 0.0, -10.0)), T)
    m.on_sample(f"fleet/{F}/obstacles/rock", obstacle((0.0, 20.0, -10.0)), T)
    m.on_sample(f"fleet/{F}/mission", encode(MissionGo(SCHEMA_VERSION, T - 5.0)), T)
    snap = m.snapshot(T + 0.1)
    json.dumps(snap, allow_nan=False)  # strict JSON: no inf/NaN anywhere
    v = rows(m, T + 0.1)[0]
    assert v["alarms"] == [] and v["link"]["health"] == "ok"
    assert v["nearest_neighbour"] == {"fleet": F, "id": 1, "distance_m": 10.0, "clearance_m": 9.0}
    assert v["nearest_obstacle"] == {"fleet": F, "id": "rock", "distance_m": 20.0,
                                     "clearance_m": 15.0}
    assert (v["fleet"], v["formation"]) == (F, "")
    assert v["distance_to_target_m"] == 100.0 and v["speed_mps"] == 1.0
    assert v["decision"]["feasible"] and (v["decision"]["group"], v["decision"]["part"]) == (1, 2)
    assert v["decision"]["compute_ms"] == 2.0 and v["decision"]["time_to_collision_s"] is None
    assert v["age_s"] == 0.1 and v["mode"] == "OFFBOARD" and v["armed"] is True
    assert snap["mission"]["time_s"] == 5.0


def test_clearances_under_their_limits_and_infeasible_decisions_alarm():
    m = FleetModel(F, d_safe_m=1.0)
    m.on_sample(f"fleet/{F}/vehicles/0/state", state(0, (0.0, 0.0, -10.0)), T)
    m.on_sample(f"fleet/{F}/vehicles/1/state", state(1, (0.5, 0.0, -10.0)), T)
    m.on_sample(f"fleet/{F}/vehicles/1/decision", decision(1, feasible=False), T)
    m.on_sample(f"fleet/{F}/obstacles/rock", obstacle((0.0, 4.0, -10.0), radius_m=5.0), T)
    r = rows(m, T)
    assert r[0]["nearest_neighbour"]["clearance_m"] == -0.5
    assert {"neighbour clearance", "obstacle clearance"} <= set(r[0]["alarms"])
    assert "infeasible" in r[1]["alarms"]
    assert m.snapshot(T)["alarms"] == 2


def test_neighbours_are_compared_at_the_same_measurement_time():
    """Vehicle 1's older state is moved forward by its velocity (1 m/s north) before comparing."""
    m = FleetModel(F)
    m.on_sample(f"fleet/{F}/vehicles/0/state", state(0, (10.5, 0.0, -10.0), t=T), T)
    m.on_sample(f"fleet/{F}/vehicles/1/state", state(1, (0.0, 0.0, -10.0), t=T - 0.5), T)
    assert rows(m, T)[0]["nearest_neighbour"]["distance_m"] == 10.0


def test_silent_vehicle_turns_stale_and_a_vanished_token_is_gone_but_still_listed():
    m = FleetModel(F, stale_after_s=1.5, forget_s=10.0)
    m.on_token(f"fleet/{F}/alive/0", True)
    m.on_sample(f"fleet/{F}/vehicles/0/state", state(0, (0.0, 0.0, -10.0)), T)
    assert rows(m, T + 1.0)[0]["link"]["health"] == "ok"
    assert rows(m, T + 2.0)[0]["link"]["health"] == "stale"
    assert "stale" in rows(m, T + 2.0)[0]["alarms"]
    m.on_token(f"fleet/{F}/alive/0", False)
    row = rows(m, T + 2.0)[0]
    assert row["link"]["health"] == "gone" and "gone" in row["alarms"]
    assert row["position_ned_m"] == [0.0, 0.0, -10.0]  # last known, not dropped
    # its process left: not flying/OFFBOARD/armed any more, the last report kept apart
    assert (row["status"], row["mode"], row["armed"], row["last_status"]) == (
        "gone", None, None, "flying")
    m.on_token(f"fleet/{F}/alive/0", True)  # back
    m.on_sample(f"fleet/{F}/vehicles/0/state", state(0, (1.0, 0.0, -10.0)), T + 3.0)
    back = rows(m, T + 3.0)[0]
    assert back["link"]["health"] == "ok" and (back["status"], back["mode"]) == ("flying", "OFFBOARD")


def test_an_obstacle_whose_track_stops_turns_stale_then_ended_and_is_no_longer_nearest():
    m = FleetModel(F, stale_after_s=1.5, forget_s=10.0)
    m.on_sample(f"fleet/{F}/vehicles/0/state", state(0, (0.0, 0.0, -10.0)), T)
    m.on_sample(f"fleet/{F}/obstacles/rock", obstacle((0.0, 20.0, -10.0)), T)
    health = {t: m.snapshot(T + t)["obstacles"][0]["health"] for t in (1.0, 2.0, 10.5)}
    assert health == {1.0: "live", 2.0: "stale", 10.5: "ended"}
    assert rows(m, T + 2.0)[0]["nearest_obstacle"]["id"] == "rock"  # stale: still avoided
    assert rows(m, T + 10.5)[0]["nearest_obstacle"] is None


def test_a_token_before_any_data_is_waiting_and_data_without_a_token_is_flagged():
    m = FleetModel(F)
    m.on_token(f"fleet/{F}/alive/7", True)
    m.on_sample(f"fleet/{F}/vehicles/8/state", state(8, (0.0, 0.0, -10.0)), T)
    r = rows(m, T)
    assert r[7]["link"]["health"] == "waiting" and r[7]["position_ned_m"] is None
    assert r[8]["link"]["health"] == "no token"
    assert rows(m, T + 11.0)[8]["link"]["health"] == "gone"  # silent past forget_s


def test_garbage_is_counted_per_key_and_reason():
    m = FleetModel(F)
    k = f"fleet/{F}/vehicles/1/state"
    m.on_sample(k, b"\x00\xffjunk", T)
    m.on_sample(k, b"", T)
    m.on_sample(k, state(2, (0.0, 0.0, 0.0)), T)  # id 2 on vehicle 1's key
    m.on_sample(k, decision(1), T)  # a decision on a state key
    m.on_sample(f"fleet/{F}/obstacles/rock", obstacle((float("nan"), 0.0, 0.0)), T)
    wrong_version = encode(MissionGo(SCHEMA_VERSION + 1, T))
    m.on_sample(f"fleet/{F}/mission", wrong_version, T)
    m.on_sample(f"fleet/{F}/whatever", b"x", T)
    m.on_token(f"fleet/{F}/alive/not-a-number", True)
    errors = m.snapshot(T)["errors"]
    assert errors["total"] == 8
    assert errors["by_key"][k] == {"undecodable": 2, "id does not match key": 1,
                                   "wrong payload for key": 1}
    assert errors["by_key"][f"fleet/{F}/obstacles/rock"] == {"non-finite number": 1}
    assert errors["by_key"][f"fleet/{F}/mission"] == {"other schema version": 1}
    assert errors["by_key"][f"fleet/{F}/whatever"] == {"unknown key": 1}
    assert m.snapshot(T)["vehicles"] == [] and m.t0_s == {}


def airspace() -> FleetModel:
    """Two fleets with the same vehicle ids, each in its own formation; fleet b's vehicle 0
    is 3 m from fleet a's vehicle 0, nearer than a's own vehicle 1."""
    m = FleetModel(None, d_safe_m=1.0)
    for fleet, formation, north in (("a", "left", 0.0), ("b", "right", 3.0)):
        for vid in (0, 1):
            m.on_token(f"fleet/{fleet}/alive/{vid}", True)
            m.on_sample(f"fleet/{fleet}/vehicles/{vid}/state",
                        state(vid, (north, 10.0 * vid, -10.0), formation=formation), T)
        m.on_sample(f"fleet/{fleet}/mission", encode(MissionGo(SCHEMA_VERSION, T - 2.0)), T)
    return m


def test_the_airspace_lists_every_fleet_apart_with_clashing_ids_and_their_formations():
    snap = airspace().snapshot(T)
    listed = [(v["fleet"], v["id"], v["formation"], v["link"]["health"]) for v in snap["vehicles"]]
    assert listed == [("a", 0, "left", "ok"), ("a", 1, "left", "ok"),
                      ("b", 0, "right", "ok"), ("b", 1, "right", "ok")]
    assert snap["fleet"] is None and snap["mission"] is None
    assert [(f["name"], f["vehicles"], f["formations"], f["health"], f["mission"]["time_s"])
            for f in snap["fleets"]] == [("a", 2, ["left"], "live", 2.0),
                                         ("b", 2, ["right"], "live", 2.0)]
    # the nearest neighbour may be of another fleet, and says which
    assert snap["vehicles"][0]["nearest_neighbour"] == {"fleet": "b", "id": 0, "distance_m": 3.0,
                                                        "clearance_m": 2.0}
    json.dumps(snap, allow_nan=False)


def test_a_fleet_whose_tokens_all_vanish_is_lost_and_stays_listed():
    m = airspace()
    m.on_token("fleet/b/alive/0", False)
    assert [f["health"] for f in m.snapshot(T)["fleets"]] == ["live", "live"]  # one of two left
    m.on_token("fleet/b/alive/1", False)
    snap = m.snapshot(T)
    assert [(f["name"], f["health"], f["gone"]) for f in snap["fleets"]] == [
        ("a", "live", 0), ("b", "lost", 2)]
    gone = [v for v in snap["vehicles"] if v["fleet"] == "b"]
    assert [(v["status"], v["last_status"], v["formation"]) for v in gone] == [
        ("gone", "flying", "right")] * 2


def test_a_monitor_of_one_fleet_ignores_the_others():
    m = FleetModel("a")
    m.on_token("fleet/b/alive/0", True)
    m.on_sample("fleet/b/vehicles/0/state", state(0, (0.0, 0.0, -10.0)), T)
    m.on_token("fleet/a/alive/0", True)
    snap = m.snapshot(T)
    assert [(v["fleet"], v["id"]) for v in snap["vehicles"]] == [("a", 0)]
    assert snap["errors"]["by_key"] == {"fleet/b/alive/0": {"unknown key": 1},
                                        "fleet/b/vehicles/0/state": {"unknown key": 1}}


def test_the_airspace_table_names_each_fleet_and_a_lost_one():
    from rich.console import Console

    from companion.monitor.table import render

    m = airspace()
    m.on_token("fleet/b/alive/0", False)
    m.on_token("fleet/b/alive/1", False)
    console = Console(record=True, width=240)
    console.print(render(m.snapshot(T)))
    text = console.export_text()
    assert "airspace - 2 fleets: a t = 2.0 s, b lost - 4 vehicles" in text
    assert "┃ fleet ┃ id ┃ formation ┃ status" in text
    a0 = next(line for line in text.splitlines() if "│ a " in line and " left " in line)
    assert "b/0 3.0/+2.0" in a0  # its nearest neighbour is fleet b's vehicle 0
    assert sum("gone (was flying)" in line and " right " in line for line in text.splitlines()) == 2


@settings(max_examples=200, deadline=None)
@given(key=st.sampled_from(["state", "decision", "obstacle", "mission", "other"]),
       data=st.binary(max_size=64))
def test_random_bytes_never_raise(key, data):
    m = FleetModel(F)
    path = {"state": "vehicles/1/state", "decision": "vehicles/1/decision",
            "obstacle": "obstacles/x", "mission": "mission", "other": "x/y/z"}[key]
    m.on_sample(f"fleet/{F}/{path}", data, T)
    json.dumps(m.snapshot(T), allow_nan=False)


def test_recording_codec_round_trips_payloads_including_infinite_time_to_collision():
    d = DecisionMsg(SCHEMA_VERSION, 3, T, (0.1, 0.2, 0.3), False, 1, 0, 0, True, "individual",
                    (1, 4), float("inf"), 0.001, 0.002)
    assert codec.from_json("DecisionMsg", codec.to_json(d)) == d
    schema = json.loads(codec.json_schema("VehicleState"))
    assert schema["type"] == "object" and "position_ned_m" in schema["properties"]
    assert "$ref" not in json.dumps(schema)


def test_table_shows_alarms_gone_vehicles_and_garbage():
    from rich.console import Console

    from companion.monitor.table import render

    m = FleetModel(F)
    m.on_token(f"fleet/{F}/alive/0", True)
    m.on_token(f"fleet/{F}/alive/1", True)
    m.on_sample(f"fleet/{F}/vehicles/0/state", state(0, (0.0, 0.0, -10.0)), T)
    m.on_sample(f"fleet/{F}/vehicles/0/decision", decision(0, feasible=False), T)
    m.on_sample(f"fleet/{F}/vehicles/1/state", state(1, (20.0, 0.0, -10.0)), T)
    m.on_token(f"fleet/{F}/alive/1", False)
    m.on_sample(f"fleet/{F}/vehicles/0/state", b"junk", T)
    console = Console(record=True, width=220)
    console.print(render(m.snapshot(T)))
    text = console.export_text()
    assert "INFEASIBLE" in text and "gone (was flying)" in text and "1 alarming" not in text
    gone_row = next(line for line in text.splitlines() if "gone (was flying)" in line)
    assert "OFFBOARD" not in gone_row and "yes" not in gone_row  # history, not its state
    assert "2 alarming" in text and "1 bad samples" in text and "undecodable x1" in text
    assert "formation" not in text and "fleet" not in text.splitlines()[2]  # unnamed, one fleet


def test_report_refuses_what_it_cannot_judge(tmp_path, capsys):
    from companion.monitor.record import Recorder
    from sim.cli import main

    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert main(["report", str(junk), "--out", str(tmp_path / "a")]) == 2
    assert "not a readable MCAP file" in capsys.readouterr().err
    empty = tmp_path / "empty.mcap"
    Recorder(empty, F).close()  # a valid recording that heard nothing
    assert main(["report", str(empty), "--out", str(tmp_path / "b")]) == 2
    assert "no MissionGo" in capsys.readouterr().err
    both = tmp_path / "airspace.mcap"
    recorder = Recorder(both, None)  # the airspace: two fleets, the same vehicle id
    for fleet in ("a", "b"):
        recorder.record_sample(f"fleet/{fleet}/mission", encode(MissionGo(SCHEMA_VERSION, T)))
        recorder.record_sample(f"fleet/{fleet}/vehicles/0/state", state(0, (0.0, 0.0, -10.0)))
    recorder.close()
    assert main(["report", str(both), "--out", str(tmp_path / "c")]) == 2
    assert "the recording holds 2 fleets (a, b); a report judges one fleet" in \
        capsys.readouterr().err
    assert not (tmp_path / "c" / "summary.json").exists()
