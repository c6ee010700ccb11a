"""Bus payloads as JSON objects with JSON schemas, for MCAP recordings.

The bus encodes payloads as msgpack arrays (fast, compact); a recording should instead be
self-describing so Foxglove and the ``mcap`` tools can open it. Each payload is recorded as a
JSON object with the bus type's field names, and each channel carries a JSON schema generated
from the bus type (so the two cannot drift).

Why the schemas are generated here rather than by ``msgspec.json.schema``: Foxglove's (and
Lichtblick's) JSON-schema parser reads only a subset of JSON Schema and rejects the rest,
and msgspec's output for our types falls outside it (``prefixItems`` with ``items: false``
for fixed-length vectors, ``enum`` without ``type`` for literals, ``anyOf`` with ``null``).
The subset: an object root with ``properties``; every property a single ``type`` (boolean,
string, number, integer, object, array); an array's ``items`` one schema with a single type.
Vectors are therefore ``{"type": "array", "items": {"type": "number"}, "minItems": 3,
"maxItems": 3}`` and literals ``{"type": "string", "enum": [...]}``.

``time_to_collision_s`` is ``inf`` when no collision is predicted; JSON has no ``inf``, so the
field is left out of the record then (not required by its schema). Recordings made before
this wrote ``null`` there; both read back as ``inf``.
"""

from __future__ import annotations

import math
from typing import Any

import msgspec
from msgspec import inspect

from companion.schema import CommandAck, DecisionMsg, MissionCommand, MissionGo, ObstacleTrack, Payload, VehicleState

__all__ = ["BadSample", "Liveliness", "PAYLOAD_TYPES", "RECORD_TYPES", "from_json",
           "json_schema", "to_json"]

_ABSENT_MEANS_INF = "time_to_collision_s"
_ABSENT_MEANS_INF_DOC = "left out when no collision is predicted (inf)"


class Liveliness(msgspec.Struct):
    """A liveliness token of ``fleet/<fleet>/alive/<id>`` appeared (true) or vanished."""

    alive: bool


#: How the ``reason`` of a refused sample of a fleet nobody admitted starts (``record``).
NOT_ADMITTED = "fleet not admitted"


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


def _reader(cls: type[msgspec.Struct]) -> type[msgspec.Struct]:
    """The type a recorded object decodes as: the bus fields by name, inf when absent/null, a
    field's own default when absent (a recording made before the field was added reads)."""
    fields: list[Any] = [(f.name, float | None, math.inf) if f.name == _ABSENT_MEANS_INF
                         else (f.name, f.type) if f.required
                         else (f.name, f.type, f.default if f.default is not msgspec.NODEFAULT
                               else msgspec.field(default_factory=f.default_factory))
                         for f in msgspec.structs.fields(cls)]
    # fields with a default must come last in a defstruct; kw_only keeps any order legal
    return msgspec.defstruct(cls.__name__, fields, kw_only=True)


PAYLOAD_TYPES: dict[str, type[Payload]] = {
    cls.__name__: cls for cls in (VehicleState, DecisionMsg, ObstacleTrack, MissionGo,
                                  MissionCommand, CommandAck)}
#: Every type a recording may hold, by schema name: the bus payloads and the monitor's own.
RECORD_TYPES: dict[str, type[msgspec.Struct]] = {**PAYLOAD_TYPES, "Liveliness": Liveliness,
                                                 "BadSample": BadSample, "BusLink": BusLink}
_decoders = {name: msgspec.json.Decoder(_reader(cls) if name in PAYLOAD_TYPES else cls)
             for name, cls in RECORD_TYPES.items()}
_encoder = msgspec.json.Encoder()

_SCALARS: dict[type, str] = {inspect.BoolType: "boolean", inspect.IntType: "integer",
                             inspect.FloatType: "number", inspect.StrType: "string"}


def _node(t: inspect.Type) -> dict[str, Any]:
    """One field's schema in the subset Foxglove parses (see the module docstring)."""
    if type(t) in _SCALARS:
        return {"type": _SCALARS[type(t)]}
    if isinstance(t, inspect.LiteralType) and all(isinstance(v, str) for v in t.values):
        return {"type": "string", "enum": sorted(t.values)}
    if isinstance(t, inspect.BytesType):  # a plan row's mask: JSON has no bytes
        return {"type": "string", "contentEncoding": "base64"}
    if isinstance(t, inspect.TupleType) and len({type(i) for i in t.item_types}) == 1:
        n = len(t.item_types)
        return {"type": "array", "items": _node(t.item_types[0]), "minItems": n, "maxItems": n}
    if isinstance(t, inspect.VarTupleType | inspect.ListType):
        return {"type": "array", "items": _node(t.item_type)}
    raise TypeError(f"no Foxglove-readable JSON schema for {t!r}")


def _schema(cls: type[msgspec.Struct]) -> dict[str, Any]:
    info = inspect.type_info(cls)
    assert isinstance(info, inspect.StructType)
    properties: dict[str, Any] = {}
    required: list[str] = []
    for f in info.fields:
        properties[f.name] = _node(f.type)
        if f.name == _ABSENT_MEANS_INF:
            properties[f.name]["description"] = _ABSENT_MEANS_INF_DOC
        else:
            required.append(f.name)
    schema: dict[str, Any] = {"title": cls.__name__, "type": "object",
                              "properties": properties, "required": required}
    doc = (cls.__doc__ or "").strip()
    if doc:
        schema["description"] = doc.splitlines()[0]
    return schema


_SCHEMAS = {name: _encoder.encode(_schema(cls)) for name, cls in RECORD_TYPES.items()}


def json_schema(name: str) -> bytes:
    """The self-contained JSON schema (no ``$ref``) of one record type."""
    return _SCHEMAS[name]


def to_json(payload: Payload | Liveliness | BadSample | BusLink) -> bytes:
    """One record's JSON object (a non-finite ``time_to_collision_s`` is left out)."""
    values = msgspec.structs.asdict(payload)
    if not math.isfinite(values.get(_ABSENT_MEANS_INF, 0.0)):
        del values[_ABSENT_MEANS_INF]
    return _encoder.encode(values)


def from_json(name: str, data: bytes) -> Payload | Liveliness | BadSample | BusLink:
    """Typed decode of a recorded message; bus payloads come back as the bus types."""
    record = _decoders[name].decode(data)
    if name not in PAYLOAD_TYPES:
        return record
    values = msgspec.structs.asdict(record)
    if values.get(_ABSENT_MEANS_INF, 0.0) is None:
        values[_ABSENT_MEANS_INF] = math.inf
    return PAYLOAD_TYPES[name](**values)
