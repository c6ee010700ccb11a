"""Fleet bus payloads: a versioned, typed schema encoded as MessagePack (msgspec).

Why msgspec/msgpack: typed decoding (a wrong type is rejected, not guessed), ~0.3 µs per
~20-field message against ~7 µs for stdlib JSON, so 100 neighbours × 20 Hz costs well under a
millisecond per second of CPU. Structs are encoded as arrays (``array_like``): compact, and the
field order below is the wire format. Any change of meaning bumps :data:`SCHEMA_VERSION`;
receivers drop messages of another version (and count them).

All vectors are local NED of the fleet frame (metres, m/s, m/s²); times are wall-clock seconds
(``time.time()``), which members must share: one machine here, GPS- or PTP-disciplined clocks
in a real fleet.
"""

from __future__ import annotations

import functools
import math
import typing
from typing import Literal

import msgspec

from .structs import Vec3

#: 2: states name their formation and carry the member's shared plan row; decisions carry the
#: common acceleration and the snapshot time. Version-1 payloads are refused and counted
#: ("other schema version"): a version-1 member shares no plan row and names no formation, so
#: flying with it would break the agreement.
#: 3: states carry the host's clock offset against the vehicle's GPS time and the time base
#: their stamps are on (docs/clocks-and-gcs.md). Version 2 and 3 readers refuse each other's
#: states alike (a v2 reader fails to decode the longer state; a v3 reader refuses version 2),
#: so a mixed fleet sees the other side as missing on both sides, and both avoid individually.
SCHEMA_VERSION = 3
#: What a daemon is doing (``status`` of a state).
#: ``holding``: a ``hold`` command keeps the formation where it was, still avoiding;
#: ``aborted``: an ``abort`` command stopped offboard (PX4 holds on its own, no avoidance).
Status = Literal["starting", "takeoff", "positioning", "ready", "flying", "arrived", "landing",
                 "failsafe", "stopped", "holding", "aborted"]


class _Payload(msgspec.Struct, array_like=True, frozen=True, forbid_unknown_fields=True):
    #: Schema version; first field of every payload.
    v: int


class VehicleState(_Payload, tag="state"):
    """``fleet/<fleet>/vehicles/<id>/state``: published every control tick."""

    id: int
    #: Measurement time of position/velocity (wall clock, s).
    t_meas_s: float
    position_ned_m: Vec3
    velocity_ned_mps: Vec3
    #: Acceleration commanded for the tick after the measurement (the consensus extrapolates with it).
    accel_ned_mps2: Vec3
    target_ned_m: Vec3
    #: Index in the fleet's member order (sorted ids).
    index: int
    mode: str
    armed: bool
    group: int
    status: Status
    #: The formation the vehicle flies in, within its fleet ("" for the fleet's unnamed one).
    formation: str = ""
    #: The member's shared plan row (see :mod:`companion.plans`): its feasible set on the
    #: snapshot of time ``plan_t_s`` as a bit mask over the candidate grid (``numpy.packbits``,
    #: 167 bytes for 1331 candidates; empty: none), and its own choice on it (index, feasible).
    plan_t_s: float = 0.0
    plan_feasible: bytes = b""
    plan_index: int = -1
    plan_ok: bool = False
    #: The member's progress on its formation's route (:mod:`companion.routes`): the route's
    #: id (0: the fleet file's; else the sequence number of the command that set it) and the
    #: waypoint index it flies to. Members that missed an advance catch up from it.
    route_id: int = 0
    waypoint: int = 0
    #: The sender's host clock minus its vehicle's GPS time (SYSTEM_TIME), seconds (positive:
    #: ahead); meaningful only when ``clock_known``.
    clock_offset_s: float = 0.0
    clock_known: bool = False
    #: What ``t_meas_s`` is on: the host's clock, or the vehicle's GPS time (``[clock] time_base``).
    time_base: Literal["host", "gps"] = "host"


class DecisionMsg(_Payload, tag="decision"):
    """``fleet/<fleet>/vehicles/<id>/decision``: what the tick chose, and why."""

    id: int
    t_s: float
    accel_ned_mps2: Vec3
    feasible: bool
    group: int
    part: int
    candidates_feasible: int
    formation_broken: bool
    #: ``formation``: the consensus snapshot; ``individual``: alone (a member was missing, or
    #: positioning before the go); ``none``: avoidance switched off.
    basis: Literal["formation", "individual", "none"]
    #: Members missing from the snapshot (fallback reason).
    missing: tuple[int, ...]
    time_to_collision_s: float
    #: The core's compute time and the tick's latency (own state in -> setpoint out), seconds.
    compute_s: float
    latency_s: float
    #: What the member's group agreed on before the member confirmed it on its fresh state:
    #: the common acceleration (alone: its own choice), the snapshot time it was decided on,
    #: the group's size, and how many members' plan rows this member had to compute itself
    #: (not received in time). Members of one group at one ``snapshot_t_s`` must agree.
    common_accel_ned_mps2: Vec3 = (0.0, 0.0, 0.0)
    snapshot_t_s: float = 0.0
    group_size: int = 1
    rows_recomputed: int = 0


class ObstacleTrack(_Payload, tag="obstacle"):
    """``fleet/<fleet>/obstacles/<id>``: a tracked obstacle sphere."""

    id: str
    t_meas_s: float
    centre_ned_m: Vec3
    velocity_ned_mps: Vec3
    radius_m: float
    source: str


class MissionGo(_Payload, tag="mission"):
    """``fleet/<fleet>/mission``: the scenario clock's epoch; scenario t=0 is ``t0_s``."""

    t0_s: float


#: What a :class:`MissionCommand` asks for (README "Commanding a flight").
Action = Literal["go", "hold", "resume", "land", "abort", "goto", "route", "shape", "return",
                 "fence"]


#: One waypoint of a ``route`` command, flat (recordings keep plain arrays): the reference
#: point n, e, d (fleet frame, m), the leg's speed (m/s; 0: ``v_max``), the hold (s) and the
#: acceptance radius (m; 0: the arrival radius).
WaypointRow = tuple[float, float, float, float, float, float]


class MissionCommand(_Payload, tag="command"):
    """``fleet/<fleet>/command``: an operator's command (only the ``mission`` role may put it).

    Every addressed vehicle answers on its :class:`CommandAck` key at once and, if it accepts,
    acts at the first control tick at or after ``t_effective_s``: the members tick in the same
    wall-clock slots, so they all switch on the same tick."""

    #: Strictly increasing per fleet: a vehicle refuses a sequence number it has seen, or one
    #: below the last it saw (a duplicate, a replay, a stale sender). The CLI uses microseconds
    #: of the wall clock, so separate invocations need no shared counter.
    seq: int
    action: Action
    #: Wall-clock time (s) the addressed vehicles act at; for ``go``, the mission's t0.
    t_effective_s: float
    #: The formations addressed; empty: every formation of the fleet. A formation the fleet
    #: file does not name is refused by every vehicle.
    formations: tuple[str, ...] = ()
    #: When the sender issued it (wall clock, s).
    sent_s: float = 0.0
    #: ``goto``: each addressed member's new target is its fleet-file target plus this (the
    #: same for every member, so the formation keeps its shape), m.
    offset_ned_m: Vec3 = (0.0, 0.0, 0.0)
    #: ``route``: the new route of the reference point (flown from its first waypoint, in the
    #: shape in force), six numbers a waypoint in :data:`WaypointRow`'s order, flat: a
    #: recording's JSON schema may hold no array of arrays (Foxglove refuses the channel).
    #: Checked by every addressed member alike (whole rows, finite, above the ground, within
    #: the altitude limits for every slot), so all accept or all refuse.
    waypoints: tuple[float, ...] = ()
    #: ``shape``: the new shape's slots (offsets from the reference point, NED m, at least one
    #: per member), three numbers a slot, flat; every member assigns them alike for the least
    #: total travel.
    slots: tuple[float, ...] = ()
    #: ``fence``: the formation's new geofence, flat (:func:`companion.geofence.fence_from_flat`:
    #: the margin, then each zone as kind, count, numbers); empty: no fence. Every addressed
    #: member checks it against its own position and the targets in force.
    fence: tuple[float, ...] = ()

    def waypoint_rows(self) -> list[WaypointRow]:
        """:attr:`waypoints` as rows; ValueError if they are not whole rows."""
        return _rows(self.waypoints, 6, "waypoints")  # type: ignore[return-value]

    def slot_rows(self) -> list[Vec3]:
        """:attr:`slots` as (n, e, d) rows; ValueError if they are not whole rows."""
        return _rows(self.slots, 3, "slots")  # type: ignore[return-value]


def _rows(flat: tuple[float, ...], width: int, name: str) -> list[tuple[float, ...]]:
    if len(flat) % width:
        raise ValueError(f"{name}: {len(flat)} numbers, not whole rows of {width}")
    return [tuple(flat[k:k + width]) for k in range(0, len(flat), width)]


class CommandAck(_Payload, tag="ack"):
    """``fleet/<fleet>/vehicles/<id>/ack``: one vehicle's answer to one command."""

    id: int
    seq: int
    action: Action
    accepted: bool
    #: Why it was refused, or what accepting means here (e.g. "already holding").
    reason: str
    t_s: float
    #: The vehicle's phase when it answered.
    status: Status


Payload = VehicleState | DecisionMsg | ObstacleTrack | MissionGo | MissionCommand | CommandAck

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(Payload)


class BadPayload(ValueError):
    """A message that must be ignored: undecodable, wrong version, or not finite."""


def encode(payload: Payload) -> bytes:
    return _encoder.encode(payload)


def decode(data: bytes) -> Payload:
    """Typed decode; raises :class:`BadPayload` for garbage, other versions, NaN or inf."""
    try:
        payload = _decoder.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise BadPayload(str(exc)) from exc
    if payload.v != SCHEMA_VERSION:
        raise BadPayload(f"schema version {payload.v}, expected {SCHEMA_VERSION}")
    if not _finite(payload):
        raise BadPayload(f"non-finite number in a {type(payload).__name__}")
    return payload


#: Field types that hold no float once decoded (msgspec rejects a float for them).
_NO_FLOAT = (int, bool, str, bytes, tuple[int, ...], tuple[str, ...])


@functools.cache
def _float_fields(cls: type) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
    """The fields :func:`_finite` looks at in a ``cls``: its float fields and its tuple-of-
    float fields (``time_to_collision_s`` left out); None when a field's type is none of
    these nor one of :data:`_NO_FLOAT` (then every field is looked at, one by one)."""
    scalars, vectors = [], []
    for f in msgspec.structs.fields(cls):
        args = typing.get_args(f.type)
        if f.name == "time_to_collision_s" or f.type in _NO_FLOAT or (
                typing.get_origin(f.type) is Literal and all(isinstance(a, str) for a in args)):
            continue
        if f.type is float:
            scalars.append(f.name)
        elif typing.get_origin(f.type) is tuple and args and all(
                a is float or a is Ellipsis for a in args):
            vectors.append(f.name)
        else:
            return None
    return tuple(scalars), tuple(vectors)


def _finite(payload: Payload) -> bool:
    """Whether every float of ``payload`` is finite. The sum of its floats is finite only if
    each of them is (a NaN or an infinity makes any sum NaN or infinite), so one sum answers
    for all of them at ~a tenth of the cost of looking at each field (every bus sample is
    checked: 620 a second at 32 vehicles); a sum that is not finite, as for finite numbers
    too large to add, is answered field by field."""
    fields = _float_fields(type(payload))
    if fields is not None:
        total = 0.0
        try:
            for name in fields[0]:
                total += getattr(payload, name)
            for name in fields[1]:
                total += sum(getattr(payload, name))
        except (OverflowError, TypeError):
            return _finite_each(payload)
        if math.isfinite(total):
            return True
    return _finite_each(payload)


def _finite_each(payload: Payload) -> bool:
    for name in payload.__struct_fields__:
        value = getattr(payload, name)
        if name == "time_to_collision_s":  # inf is its "no collision predicted"
            continue
        if isinstance(value, float) and not math.isfinite(value):
            return False
        if isinstance(value, tuple) and not all(math.isfinite(x) for x in value
                                                if isinstance(x, float)):
            return False
    return True
