"""Flight recordings: every sample of a fleet's bus into an MCAP file, and back.

One channel per key expression (topic = the key), messages as JSON objects with a JSON
schema per payload type (``codec``), so Foxglove and the ``mcap`` tools open a recording
as it is. ``log_time`` is the receive time, ``publish_time`` the measurement time where the
payload has one. Liveliness tokens appearing/vanishing are recorded on their key
(``fleet/<fleet>/alive/<id>``, ``Liveliness``); samples the schema rejects on
``monitor/bad_samples`` (``BadSample``, bytes kept), so nothing heard is lost. A fleet's
recorder given the fleets it admits (``admitted``) also hears every other fleet's samples and
records them there as refused ("not admitted"): traffic under a fleet name nobody admits (a
replay, or an attacker speaking as another fleet) is named in the recording, not lost.

Why a writer thread: Zenoh callbacks must not block, and encoding plus file I/O is tens of
microseconds. Callbacks only stamp and enqueue. The thread closes a chunk at least every
``flush_every_s``, so a SIGKILL loses at most that much plus the index; :func:`read_recording`
then reads the file linearly up to the last whole chunk. ``close()`` (Ctrl-C, SIGTERM) writes
everything received and the index.
"""

from __future__ import annotations

import math
import queue
import struct
import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import zenoh
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import IndexType, Writer

from companion.keys import ALL_FLEETS, fleet_of, parse_any, watched_keys
from companion.plausibility import Plausibility
from companion.schema import BadPayload, CommandAck, DecisionMsg, ObstacleTrack, VehicleState, decode

from . import codec

BAD_TOPIC = "monitor/bad_samples"
#: The recorder's own bus link going down / coming back (``BusLink``): the recording's gaps.
BUS_TOPIC = "monitor/bus"
_STOP = object()
#: Queued in place of a liveliness flag: a sample of a fleet that is not admitted.
_NOT_ADMITTED = object()


def _publish_ns(payload: object, recv_ns: int) -> int:
    """Measurement time of the payload (ns) where it has a sane one, else the receive time."""
    t_s = getattr(payload, "t_meas_s", getattr(payload, "t_s", None))
    if isinstance(t_s, float) and math.isfinite(t_s) and 0.0 <= t_s < 2**62 / 1e9:
        return int(t_s * 1e9)
    return recv_ns


class Recorder:
    """Records ``fleet/<fleet>/**`` and the fleet's liveliness into ``path`` until closed;
    ``fleet`` None: every fleet's (``fleet/**``), the airspace. Each record's topic is its
    key, so a vehicle's fleet is in its topic and its formation in its states."""

    def __init__(self, path: Path, fleet: str | None, metadata: dict[str, str] | None = None,
                 flush_every_s: float = 1.0, plausibility: Plausibility | None = None,
                 on_record: Callable[[str, object], None] | None = None,
                 admitted: Collection[str] | None = None) -> None:
        self.path, self.fleet, self.flush_every_s = Path(path), fleet, flush_every_s
        #: With ``fleet``: the other fleets it admits (their samples are theirs to record);
        #: every fleet's samples are then heard and those of the fleets not admitted recorded
        #: as refused. None: ``fleet``'s samples only.
        self.admitted = None if admitted is None or fleet is None else frozenset(admitted)
        #: States/tracks it refuses are recorded as refused (bad samples), never as the truth.
        self.plausibility = plausibility
        #: Called on the writer thread with each record's topic and the record as written (bus
        #: payloads typed, refused samples as ``BadSample`` on ``BAD_TOPIC``): a process that
        #: also judges the flight (mission control) hears the bus once, not twice.
        self.on_record = on_record
        self.messages = 0
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._entities: list[zenoh.Subscriber] = []
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = self.path.open("wb")  # here: a bad path fails the caller now
        self._metadata = metadata
        self._writer: Writer | None = None  # started by the first message, or at close
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        #: Messages written per channel: the MCAP sequence number (from 1, per channel).
        self._sequence: dict[int, int] = {}
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()

    def _start(self, empty: bool) -> Writer:
        """The MCAP writer, with only the summary groups the file will have: an empty group
        is a summary offset pointing at nothing (``pymcap-cli doctor``:
        SUMMARY_OFFSET_WITHOUT_GROUP). No attachments ever; schemas, channels and chunks only
        when a message came; metadata only when given."""
        indexes = IndexType.NONE if empty else IndexType.CHUNK | IndexType.MESSAGE
        if self._metadata:
            indexes |= IndexType.METADATA
        writer = Writer(self._file, index_types=indexes, repeat_schemas=not empty,
                        repeat_channels=not empty)
        writer.start(profile="", library="formation-companion monitor")
        if self._metadata:
            writer.add_metadata("flight", self._metadata)
        self._writer = writer
        return writer

    def attach(self, session: zenoh.Session) -> Recorder:
        """Start hearing the fleet on ``session`` (liveliness with history: who is already up)."""
        own = f"fleet/{self.fleet}/"

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            if self.admitted is None or key.startswith(own):
                self.record_sample(key, sample.payload.to_bytes())
            elif fleet_of(key) not in self.admitted:
                self._queue.put((time.time_ns(), key, sample.payload.to_bytes(), _NOT_ADMITTED))

        def on_alive(sample: zenoh.Sample) -> None:
            self.record_alive(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        samples, tokens = watched_keys(self.fleet)
        samples = samples if self.admitted is None else ALL_FLEETS
        self._entities += [
            session.declare_subscriber(samples, on_sample),
            session.liveliness().declare_subscriber(tokens, on_alive, history=True)]
        return self

    def mark_bus(self, connected: bool, routers: int, peers: int,
                 recv_ns: int | None = None) -> None:
        """Record that this recorder lost (or regained) the bus (``BusLink`` on BUS_TOPIC)."""
        self._queue.put((time.time_ns() if recv_ns is None else recv_ns, BUS_TOPIC, b"",
                         codec.BusLink(connected, routers, peers)))

    def _refusal(self, key: str, record: object) -> str | None:
        """Why ``record`` heard on ``key`` is no truth: its id is not its key's (it speaks for
        another vehicle than the one whose key it may publish), or it is implausible."""
        where = parse_any(key)
        if isinstance(record, (VehicleState, DecisionMsg, ObstacleTrack, CommandAck)):
            if where is not None and where[2] != str(record.id):
                return f"id {record.id} does not match its key"
        if self.plausibility is not None and isinstance(record, (VehicleState, ObstacleTrack)):
            return self.plausibility.check(record, where[0] if where else None)
        return None

    def record_sample(self, key: str, data: bytes, recv_ns: int | None = None) -> None:
        """Record one sample of ``key`` (any thread; only stamps and enqueues)."""
        self._queue.put((time.time_ns() if recv_ns is None else recv_ns, key, data, None))

    def record_alive(self, key: str, alive: bool, recv_ns: int | None = None) -> None:
        """Record a liveliness token of ``key`` appearing (True) or vanishing (False)."""
        self._queue.put((time.time_ns() if recv_ns is None else recv_ns, key, b"", alive))

    def close(self) -> None:
        """Stop hearing, write out everything already received, and finish the file."""
        for entity in self._entities:
            entity.undeclare()
        self._entities.clear()
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join()

    # ---- writer thread -------------------------------------------------------------------
    def _run(self) -> None:
        next_flush_s = time.monotonic() + self.flush_every_s
        try:
            while True:
                try:
                    item = self._queue.get(timeout=max(0.0, next_flush_s - time.monotonic()))
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    self._write(*item)  # type: ignore[misc]
                if time.monotonic() >= next_flush_s:
                    if self._writer is not None:
                        self._writer.flush()
                    next_flush_s = time.monotonic() + self.flush_every_s
        finally:
            (self._writer or self._start(empty=True)).finish()
            self._file.close()

    def _write(self, recv_ns: int, key: str, data: bytes,
               alive: bool | codec.BusLink | None) -> None:
        record: object
        if isinstance(alive, codec.BusLink):
            record, topic = alive, key
        elif alive is _NOT_ADMITTED:
            record = codec.BadSample(key, f"{codec.NOT_ADMITTED}: fleet {fleet_of(key)!r} is not "
                                          f"{self.fleet!r} and not in its [fleet] admit: "
                                          "refused, never avoided", len(data), data.hex())
            topic = BAD_TOPIC
        elif alive is not None:
            record, topic = codec.Liveliness(alive), key
        else:
            try:
                record, topic = decode(data), key
                why = self._refusal(key, record)
                if why is not None:
                    raise BadPayload(why)
            except BadPayload as exc:
                record = codec.BadSample(key, str(exc)[:200], len(data), data.hex())
                topic = BAD_TOPIC
        name = type(record).__name__
        writer = self._writer or self._start(empty=False)
        channel = self._channels.get((topic, name))
        if channel is None:
            schema = self._schemas.get(name)
            if schema is None:
                schema = self._schemas[name] = writer.register_schema(
                    name, "jsonschema", codec.json_schema(name))
            channel = self._channels[(topic, name)] = writer.register_channel(
                topic, "json", schema)
        sequence = self._sequence[channel] = self._sequence.get(channel, 0) + 1
        writer.add_message(channel, log_time=recv_ns, data=codec.to_json(record),  # type: ignore[arg-type]
                                 publish_time=_publish_ns(record, recv_ns), sequence=sequence)
        self.messages += 1
        if self.on_record is not None:
            self.on_record(topic, record)


@dataclass(frozen=True)
class Recorded:
    """One recorded message: receive time, topic (the key) and the typed record."""

    recv_s: float
    topic: str
    record: object


@dataclass(frozen=True)
class Recording:
    messages: list[Recorded]  # in receive order
    metadata: dict[str, dict[str, str]]
    #: False: the file ends early (the recorder was killed, or the file was cut): what is here
    #: is every whole record before the cut. True only with the footer and the closing magic.
    complete: bool


class RecordingError(ValueError):
    """A file that is no readable recording; the message says why (without the path)."""


_MAGIC = b"\x89MCAP0\r\n"


def read_recording(path: Path) -> Recording:
    """Read a recording linearly, tolerating a missing end (a killed recorder).

    Raises :class:`RecordingError` for a missing or unreadable file and for one that is not
    MCAP, so every command can say which and exit 2."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    messages: list[Recorded] = []
    metadata: dict[str, dict[str, str]] = {}
    footer = complete = False
    try:
        f = Path(path).open("rb")
    except FileNotFoundError as exc:
        raise RecordingError("no such file") from exc
    except OSError as exc:
        raise RecordingError(f"cannot read it ({exc.strerror})") from exc
    with f:
        head = f.read(len(_MAGIC))
        if len(head) < len(_MAGIC) and _MAGIC.startswith(head):
            raise RecordingError(f"recording truncated before MCAP's header ({len(head)} bytes): "
                                 f"the recorder was killed before it wrote anything")
        if head != _MAGIC:
            raise RecordingError("not a readable MCAP file (it does not start with MCAP's magic)")
        f.seek(0)
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas[rec.schema_id])
                elif isinstance(rec, Message):
                    topic, name = channels[rec.channel_id]
                    if name in codec.RECORD_TYPES:
                        messages.append(Recorded(rec.log_time / 1e9, topic,
                                                 codec.from_json(name, rec.data)))
                elif isinstance(rec, Metadata):
                    metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    footer = True
            complete = footer  # the footer and the closing magic after it: the whole file
        except (EndOfFile, struct.error):  # truncated: keep every whole record before the cut
            pass
        except McapError as exc:
            raise RecordingError(f"not a readable MCAP file ({exc})") from exc
    messages.sort(key=lambda m: m.recv_s)
    return Recording(messages, metadata, complete)
