"""``fleet-sim replay FLIGHT.mcap``: a recorded flight back on the bus, for the monitor.

Every recorded message is published again on its key at its recorded receive time, scaled
by ``--speed`` (0: as fast as possible): payloads re-encoded as the bus encodes them,
rejected samples as their original bytes, and liveliness tokens declared and undeclared as
they were seen, so a monitor discovers the replayed vehicles as it would live ones.
Payload times are left as recorded (the monitor ages samples by receive time). ``--fleet``
replays under another fleet name, so a replay never mixes into a flying fleet of the same
name; on a secured bus the replay role publishes only under a ``replay-`` name, which no
fleet may fly as or admit.

Zenoh drops what a bus's access control denies without telling the publisher, so the replay
hears itself: a second session (the witness, with the same credentials, as a client of the
same router or peer) counts each replayed sample that came back over the bus. What never came
back was refused (or dropped); nothing back at all is exit 1, not a "replayed N messages".
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import msgspec
import zenoh

from companion.bus import zenoh_config
from companion.config import ConfigError, ZenohSettings, endpoint_host
from companion.keys import Keys, fleet_of
from companion.monitor.cli import add_bus_arguments, bus_settings, fleet_defaults
from companion.monitor.codec import PAYLOAD_TYPES, BadSample, Liveliness
from companion.monitor.record import Recording, RecordingError, read_recording
from companion.schema import encode

#: After the last put, how long the witness may go without hearing one more before the count
#: is final, and how long it waits at most.
SETTLE_S, SETTLE_MAX_S = 1.0, 10.0
#: How long the witness's subscription may take to reach the replay's session (and to leave
#: it), and the moment more its route gets when a monitor's subscription already matched.
WITNESS_MATCH_S, WITNESS_ROUTE_S = 2.0, 0.2


class Witness:
    """Hears the replayed keys on its own session and counts the samples that match what was
    put (key and bytes), so another fleet's live traffic on the same keys is not counted."""

    def __init__(self, session: zenoh.Session, prefixes: set[str]) -> None:
        self.session = session
        self._lock = threading.Lock()
        self._expected: Counter[tuple[str, int]] = Counter()
        self.heard = 0
        self._subscribers = [session.declare_subscriber(f"{p}**", self._on) for p in sorted(prefixes)]

    def expect(self, key: str, data: bytes) -> None:
        """Call before putting ``data`` on ``key`` (so its echo cannot come first)."""
        with self._lock:
            self._expected[(key, hash(data))] += 1

    def _on(self, sample: zenoh.Sample) -> None:
        item = (str(sample.key_expr), hash(sample.payload.to_bytes()))
        with self._lock:
            if self._expected[item]:
                self._expected[item] -= 1
                self.heard += 1

    def settle(self, puts: int) -> int:
        """Wait until every put was heard, or none more for SETTLE_S; the number heard."""
        deadline = time.monotonic() + SETTLE_MAX_S
        last, last_change_s = -1, time.monotonic()
        while self.heard < puts and time.monotonic() < deadline:
            if self.heard != last:
                last, last_change_s = self.heard, time.monotonic()
            elif time.monotonic() - last_change_s >= SETTLE_S:
                break
            time.sleep(0.05)
        return self.heard

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self.session.close()


def witness_settings(settings: ZenohSettings) -> ZenohSettings:
    """The witness's bus: the replay's credentials, as a client of the endpoints the replay
    connects to (it hears what the router or peer passed on, nothing sent to it directly); a
    replay that only listens is connected to on its own endpoints."""
    if settings.connect:
        return msgspec.structs.replace(settings, mode="client", listen=[])
    local = []
    for endpoint in settings.listen:
        host = endpoint_host(endpoint)
        if host in ("0.0.0.0", "::", ""):
            proto, _, address = endpoint.partition("/")
            endpoint = f"{proto}/127.0.0.1:{address.rpartition(':')[2]}"
        local.append(endpoint)
    return msgspec.structs.replace(settings, connect=local, listen=[])


@dataclass(frozen=True)
class Replayed:
    #: Messages published: data samples and liveliness changes.
    sent: int
    #: Data samples among them (what the witness can hear back).
    puts: int
    #: Data samples the witness heard back on the bus; None: no witness.
    heard: int | None

    @property
    def refused(self) -> int | None:
        return None if self.heard is None else self.puts - self.heard


def replay(rec: Recording, session: zenoh.Session, speed: float = 1.0,
           fleet: str | None = None, witness: Witness | None = None) -> Replayed:
    """Publish ``rec`` on ``session``; ``witness``: counts what came back over the bus."""
    rename = Keys(fleet).rename if fleet is not None else str
    tokens: dict[str, zenoh.LivelinessToken] = {}
    sent = puts = 0

    def put(key: str, data: bytes) -> None:
        nonlocal puts
        if witness is not None:
            witness.expect(key, data)
        session.put(key, data)
        puts += 1

    start_s = time.monotonic()
    first_s = rec.messages[0].recv_s if rec.messages else 0.0
    try:
        for m in rec.messages:
            if speed > 0:
                time.sleep(max(0.0, start_s + (m.recv_s - first_s) / speed - time.monotonic()))
            record = m.record
            if isinstance(record, Liveliness):
                key = rename(m.topic)
                if record.alive and key not in tokens:
                    tokens[key] = session.liveliness().declare_token(key)
                elif not record.alive and key in tokens:
                    tokens.pop(key).undeclare()
            elif isinstance(record, BadSample):
                put(rename(record.key), bytes.fromhex(record.data_hex))
            elif isinstance(record, tuple(PAYLOAD_TYPES.values())):
                put(rename(m.topic), encode(record))
            sent += 1
    finally:
        for token in tokens.values():
            token.undeclare()
    return Replayed(sent, puts, None if witness is None else witness.settle(puts))


def replayed_prefixes(rec: Recording, fleet: str | None) -> set[str]:
    """The key prefixes the replay puts under: ``fleet/<name>/`` of each fleet it speaks as."""
    if fleet is not None:
        return {Keys(fleet).prefix}
    names = {fleet_of(m.record.key if isinstance(m.record, BadSample) else m.topic)
             for m in rec.messages if not isinstance(m.record, Liveliness)}
    return {Keys(n).prefix for n in names if n is not None} if None not in names else {""}


def _open_witness(settings: ZenohSettings, rec: Recording, fleet: str | None,
                  probe: zenoh.Publisher) -> Witness | None:
    """The witness, subscribed and matched: the probe's matching status turns true once the
    witness's subscription has reached the replay's session over the bus (when a monitor made
    it true already, a moment more for the witness's route)."""
    try:
        witness = Witness(zenoh.open(zenoh_config(witness_settings(settings))),
                          replayed_prefixes(rec, fleet))
    except zenoh.ZError as exc:
        print(f"fleet-sim replay: warning: cannot open a second session to hear the replay "
              f"back ({exc}): what the bus refuses goes uncounted", file=sys.stderr)
        return None
    deadline = time.monotonic() + WITNESS_MATCH_S
    already = probe.matching_status.matching
    while not probe.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(WITNESS_ROUTE_S if already else 0.0)
    return witness


def _matched_without_witness(probe: zenoh.Publisher) -> bool:
    """Whether someone besides the (closed) witness still subscribes to the probe's key."""
    deadline = time.monotonic() + WITNESS_MATCH_S
    while probe.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.02)
    return probe.matching_status.matching


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", help="MCAP file (companion monitor --record, fleet-sim run)")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="time scale: 1 recorded speed, 10 ten times faster, 0 no waiting")
    parser.add_argument("--wait-s", type=float, default=1.0,
                        help="wait this long after connecting so subscribers are matched (default 1)")
    add_bus_arguments(parser)


def main_from_args(args: argparse.Namespace) -> int:
    """Check the arguments and read the whole recording before joining the bus: a missing or
    broken file, or settings that reach no one, are exit 2 with the reason."""
    try:
        fleet, settings = bus_settings(args, fleet_defaults(args))
        if not (math.isfinite(args.speed) and args.speed >= 0):
            raise ConfigError(f"--speed must be a finite number >= 0, got {args.speed}")
        if not (math.isfinite(args.wait_s) and args.wait_s >= 0):
            raise ConfigError(f"--wait-s must be a finite number >= 0, got {args.wait_s}")
        rec = read_recording(Path(args.recording))
        if all(isinstance(m.record, Liveliness) for m in rec.messages):
            raise RecordingError("it holds no bus messages: nothing to replay")
    except RecordingError as exc:
        print(f"fleet-sim replay: {args.recording}: {exc}", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"fleet-sim replay: {exc}", file=sys.stderr)
        return 2
    try:
        session = zenoh.open(zenoh_config(settings))
    except zenoh.ZError as exc:
        print(f"fleet-sim replay: cannot join the bus ({settings.mode}, connect "
              f"{settings.connect or '-'}): {exc}", file=sys.stderr)
        return 2
    witness: Witness | None = None
    try:
        # Zenoh publishes to no one without complaint: say so (a monitor may still join). The
        # probe is a data key, declared before the wait so the router can tell it who listens.
        first = next(m.topic for m in rec.messages if not isinstance(m.record, Liveliness))
        probe = session.declare_publisher(Keys(fleet).rename(first) if fleet else first)
        time.sleep(args.wait_s)
        if not probe.matching_status.matching:
            print(f"fleet-sim replay: warning: nothing subscribes to {probe.key_expr} after "
                  f"{args.wait_s:g} s: no monitor hears this replay yet (same router? same "
                  "fleet name?)", file=sys.stderr, flush=True)
        witness = _open_witness(settings, rec, fleet, probe)
        done = replay(rec, session, args.speed, fleet, witness)
        if witness is not None:
            witness.close()
            witness = None
        heard = _matched_without_witness(probe)
    except KeyboardInterrupt:
        return 130
    finally:
        if witness is not None:
            witness.close()
        session.close()
    through = "" if not done.refused else \
        f": {done.heard} of {done.puts} samples came back over the bus, {done.refused} refused " \
        f"(the access control's deny, or dropped)"
    print(f"replayed {done.sent} messages from {args.recording}{through}"
          + ("" if rec.complete else " (recording ends early: recorder was killed)")
          + ("" if heard else " - no subscriber was there at the end"))
    if done.heard == 0 and done.puts:
        print("fleet-sim replay: the bus refused every sample: a replay credential may publish "
              "only under a replay's name, fleet/replay-*/ (give --fleet replay-NAME); "
              "check the router's access control and the credentials", file=sys.stderr)
        return 1
    if done.refused:
        print(f"fleet-sim replay: warning: {done.refused} of {done.puts} samples did not come "
              f"back over the bus", file=sys.stderr)
    return 0
