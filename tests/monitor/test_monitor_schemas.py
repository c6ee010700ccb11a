"""The recording's JSON schemas: Foxglove's parser accepts every one, and they are true
(every record the codec writes validates against its schema, with ``jsonschema``)."""

from __future__ import annotations

import json
import math

import jsonschema
import msgspec
import pytest

from companion.monitor import codec
from companion.schema import (
    SCHEMA_VERSION,
    CommandAck,
    DecisionMsg,
    MissionCommand,
    MissionGo,
    ObstacleTrack,
    VehicleState,
)

from .foxglove_rules import foxglove_problems

STATE = VehicleState(SCHEMA_VERSION, 3, 1.7e9, (1.0, 2.0, -3.0), (0.5, 0.0, 0.0), (0.0, 0.1, 0.0),
                     (60.0, 0.0, -10.0), 2, "OFFBOARD", True, 0, "flying")
DECISION = DecisionMsg(SCHEMA_VERSION, 3, 1.7e9, (0.0, 0.1, 0.0), True, 0, 1, 7, False, "individual", (4,),
                       2.5, 0.004, 0.02)
RECORDS = {"VehicleState": STATE, "DecisionMsg": DECISION,
           "ObstacleTrack": ObstacleTrack(SCHEMA_VERSION, "crosser", 1.7e9, (10.0, 5.0, -8.0),
                                          (0.0, -3.0, 0.0), 6.0, "truth"),
           "MissionGo": MissionGo(SCHEMA_VERSION, 1.7e9),
           "MissionCommand": MissionCommand(SCHEMA_VERSION, 17, "hold", 1.7e9, ("a",), 1.7e9),
           "CommandAck": CommandAck(SCHEMA_VERSION, 3, 17, "hold", True, "holding", 1.7e9,
                                    "holding"),
           "Liveliness": codec.Liveliness(True),
           "BadSample": codec.BadSample("fleet/f/vehicles/1/state", "undecodable", 2, "c1c2"),
           "BusLink": codec.BusLink(False, 0, 4)}


@pytest.mark.parametrize("name", sorted(codec.RECORD_TYPES))
def test_foxglove_parses_every_record_schema(name):
    schema = json.loads(codec.json_schema(name))
    assert foxglove_problems(schema) == []
    assert schema["title"] == name and set(schema["properties"]) >= set(schema["required"])


def test_the_rules_reject_what_foxglove_rejects():
    """The checker is not a rubber stamp: the schemas msgspec generates for the payloads as
    objects (what recordings carried before) fail it exactly where Foxglove failed."""
    problems = []
    for cls in (VehicleState, DecisionMsg, ObstacleTrack):
        as_object = msgspec.defstruct(cls.__name__, [
            (f.name, f.type | None if f.name == "time_to_collision_s" else f.type)
            for f in msgspec.structs.fields(cls)])
        problems += foxglove_problems(msgspec.json.schema(as_object)["$defs"][cls.__name__])
    assert any(p.endswith(".position_ned_m: unsupported array item type None") for p in problems)
    assert any(p.endswith(".status: unsupported field type None") for p in problems)  # enum
    assert any(p.endswith(".time_to_collision_s: unsupported field type None") for p in problems)
    assert foxglove_problems({"type": "object", "properties": {"x": {"type": ["number", "null"]}}})
    assert foxglove_problems({"type": "object", "properties": {"x": {"type": "null"}}})


@pytest.mark.parametrize("name", sorted(RECORDS))
def test_every_record_validates_against_its_schema_and_reads_back(name):
    record = RECORDS[name]
    data = codec.to_json(record)
    jsonschema.validate(json.loads(data), json.loads(codec.json_schema(name)))
    assert codec.from_json(name, data) == record


def test_no_collision_predicted_is_left_out_and_reads_back_as_inf():
    endless = msgspec.structs.replace(DECISION, time_to_collision_s=math.inf)
    obj = json.loads(codec.to_json(endless))
    assert "time_to_collision_s" not in obj and obj["compute_s"] == 0.004
    jsonschema.validate(obj, json.loads(codec.json_schema("DecisionMsg")))
    assert codec.from_json("DecisionMsg", codec.to_json(endless)).time_to_collision_s == math.inf
    # recordings made before wrote null there
    old = dict(obj, time_to_collision_s=None)
    assert codec.from_json("DecisionMsg", json.dumps(old).encode()) == endless


@pytest.mark.parametrize("name", sorted(codec.PAYLOAD_TYPES))
def test_a_record_from_before_a_defaulted_field_reads_with_its_default(name):
    """A field added with a default (MissionCommand.fence, say) leaves older recordings
    readable: the field takes its default, as the bus decoder gives it."""
    cls = codec.PAYLOAD_TYPES[name]
    record = RECORDS[name]
    obj = json.loads(codec.to_json(record))
    optional = [f for f in msgspec.structs.fields(cls) if not f.required and f.name in obj]
    for f in optional:
        older = {k: v for k, v in obj.items() if k != f.name}
        got = codec.from_json(name, json.dumps(older).encode())
        default = f.default if f.default is not msgspec.NODEFAULT else f.default_factory()
        assert getattr(got, f.name) == default or f.name == "time_to_collision_s", (f.name, got)


def test_a_wrong_vector_length_or_status_fails_validation():
    schema = json.loads(codec.json_schema("VehicleState"))
    obj = json.loads(codec.to_json(STATE))
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(dict(obj, position_ned_m=[1.0, 2.0]), schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(dict(obj, status="dancing"), schema)


def test_a_recording_of_every_record_type_reads_in_every_reader(tmp_path):
    """Every schema the recorder writes (all nine record types, garbage and a bus outage included) passes
    Foxglove's rules as read back from the file by the TypeScript reader, every message
    validates, and pymcap-cli doctor finds no error or warning."""
    from companion.monitor.record import BAD_TOPIC, BUS_TOPIC, Recorder, read_recording
    from companion.schema import encode

    from .mcap_check import check_recording

    path = tmp_path / "all.mcap"
    recorder = Recorder(path, "f", metadata={"scenario": "s"})
    t_ns = int(1.7e9 * 1e9) + 10**8  # received 0.1 s after the payloads' measurement time
    recorder.record_alive("fleet/f/alive/3", True, t_ns)
    for i in range(3):
        recorder.record_sample("fleet/f/vehicles/3/state", encode(STATE), t_ns + i)
        recorder.record_sample("fleet/f/vehicles/3/decision", encode(
            msgspec.structs.replace(DECISION, time_to_collision_s=math.inf if i else 2.5)), t_ns + i)
    recorder.record_sample("fleet/f/obstacles/crosser", encode(RECORDS["ObstacleTrack"]), t_ns)
    recorder.record_sample("fleet/f/mission", encode(RECORDS["MissionGo"]), t_ns)
    recorder.record_sample("fleet/f/command", encode(RECORDS["MissionCommand"]), t_ns)
    recorder.record_sample("fleet/f/vehicles/3/ack", encode(RECORDS["CommandAck"]), t_ns)
    recorder.record_sample("fleet/f/vehicles/3/state", b"\x00garbage", t_ns)
    recorder.record_alive("fleet/f/alive/3", False, t_ns + 5)
    recorder.mark_bus(False, 0, 4, t_ns + 6)
    recorder.close()
    seen = check_recording(path)
    assert seen["messages"] == 14 and seen["topics"] == {
        "fleet/f/alive/3": 2, "fleet/f/vehicles/3/state": 3, "fleet/f/vehicles/3/decision": 3,
        "fleet/f/obstacles/crosser": 1, "fleet/f/mission": 1, "fleet/f/command": 1,
        "fleet/f/vehicles/3/ack": 1, BAD_TOPIC: 1, BUS_TOPIC: 1}
    rec = read_recording(path)
    assert {type(m.record).__name__ for m in rec.messages} == set(codec.RECORD_TYPES)
    assert [m.record.time_to_collision_s for m in rec.messages
            if isinstance(m.record, DecisionMsg)] == [2.5, math.inf, math.inf]


def test_the_recorder_hands_on_each_record_as_written(tmp_path):
    """``on_record`` hears what the file gets, typed, refused samples as BadSample: mission
    control judges the flight on it instead of hearing the bus a second time."""
    from companion.monitor.record import BAD_TOPIC, Recorder, read_recording
    from companion.schema import encode

    heard: list[tuple[str, object]] = []
    recorder = Recorder(tmp_path / "r.mcap", "f", on_record=lambda *item: heard.append(item))
    recorder.record_sample("fleet/f/vehicles/3/state", encode(STATE))
    recorder.record_sample("fleet/f/vehicles/4/state", encode(STATE))  # id 3 on 4's key
    recorder.record_sample("fleet/f/vehicles/3/decision", encode(DECISION))
    recorder.close()
    assert [(topic, type(record).__name__) for topic, record in heard] == [
        ("fleet/f/vehicles/3/state", "VehicleState"), (BAD_TOPIC, "BadSample"),
        ("fleet/f/vehicles/3/decision", "DecisionMsg")]
    assert heard[0][1] == STATE
    assert [m.record for m in read_recording(tmp_path / "r.mcap").messages] == \
        [record for _, record in heard]
