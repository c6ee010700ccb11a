"""Bus payloads as JSON objects with JSON schemas, for MCAP recordings.

The bus encodes payloads as msgpack arrays (fast, compact); a recording should instead be
self-describing so Foxglove and the ``mcap`` tools can open it. Each payload type gets a
mirror Struct with the same fields as an object (generated from the bus schema, so the two
cannot drift), whose msgspec JSON schema is the channel's schema. ``time_to_collision_s`` is
``inf`` when no collision is predicted; JSON has no ``inf``, so it is ``null`` on record.
"""

from __future__ import annotations

import math
from typing import Any

import msgspec

from companion.schema import DecisionMsg, MissionGo, ObstacleTrack, Payload, VehicleState

_NULL_MEANS_INF = "time_to_collision_s"


class Liveliness(msgspec.Struct):
    """A liveliness token of ``fleet/<fleet>/alive/<id>`` appeared (true) or vanished."""

    alive: bool


class BadSample(msgspec.Struct):
    """A sample the bus schema rejects, kept with its bytes so a replay can send it again."""

    key: str
    reason: str
    size_bytes: int
    data_hex: str


class BusLink(msgspec.Struct):
    """The recorder's own link to the bus went down (``connected`` false: no router; only
    direct peer links, if any, carry samples from here on) or came back."""

    connected: bool
    routers: int
    peers: int


def _mirror(cls: type[msgspec.Struct]) -> type[msgspec.Struct]:
    fields = [(f.name, f.type | None if f.name == _NULL_MEANS_INF else f.type)
              for f in msgspec.structs.fields(cls)]
    return msgspec.defstruct(cls.__name__, fields)


PAYLOAD_TYPES: dict[str, type[Payload]] = {
    cls.__name__: cls for cls in (VehicleState, DecisionMsg, ObstacleTrack, MissionGo)}
_MIRRORS = {name: _mirror(cls) for name, cls in PAYLOAD_TYPES.items()}
#: Every schema a recording may hold, by name: the bus payloads' mirrors and the monitor's own.
RECORD_TYPES: dict[str, type[msgspec.Struct]] = {**_MIRRORS, "Liveliness": Liveliness,
                                                 "BadSample": BadSample, "BusLink": BusLink}
_decoders = {name: msgspec.json.Decoder(cls) for name, cls in RECORD_TYPES.items()}
_encoder = msgspec.json.Encoder()


def json_schema(name: str) -> bytes:
    """The self-contained JSON schema (no ``$ref``) of one record type."""
    schema: dict[str, Any] = msgspec.json.schema(RECORD_TYPES[name])
    body = schema.get("$defs", {}).get(name, schema)
    if name == "DecisionMsg":
        body["properties"][_NULL_MEANS_INF]["description"] = "null: no collision predicted (inf)"
    return _encoder.encode(body)


def to_json(payload: Payload | Liveliness | BadSample | BusLink) -> bytes:
    """One record's JSON object (non-finite ``time_to_collision_s`` becomes null)."""
    return _encoder.encode(msgspec.structs.asdict(payload))


def from_json(name: str, data: bytes) -> Payload | Liveliness | BadSample | BusLink:
    """Typed decode of a recorded message; bus payloads come back as the bus types."""
    record = _decoders[name].decode(data)
    if name not in PAYLOAD_TYPES:
        return record
    values = msgspec.structs.asdict(record)
    if _NULL_MEANS_INF in values and values[_NULL_MEANS_INF] is None:
        values[_NULL_MEANS_INF] = math.inf
    return PAYLOAD_TYPES[name](**values)
