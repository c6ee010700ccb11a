"""``fleet-sim replay FLIGHT.mcap``: a recorded flight back on the bus, for the monitor.

Every recorded message is published again on its key at its recorded receive time, scaled
by ``--speed`` (0: as fast as possible): payloads re-encoded as the bus encodes them,
rejected samples as their original bytes, and liveliness tokens declared and undeclared as
they were seen, so a monitor discovers the replayed vehicles as it would live ones.
Payload times are left as recorded (the monitor ages samples by receive time). ``--fleet``
replays under another fleet name, so a replay never mixes into a flying fleet of the same
name.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import zenoh

from companion.bus import zenoh_config
from companion.keys import Keys
from companion.config import ConfigError
from companion.monitor.cli import add_bus_arguments, bus_settings, fleet_defaults
from companion.monitor.codec import PAYLOAD_TYPES, BadSample, Liveliness
from companion.monitor.record import Recording, RecordingError, read_recording
from companion.schema import encode


def replay(rec: Recording, session: zenoh.Session, speed: float = 1.0,
           fleet: str | None = None) -> int:
    """Publish ``rec`` on ``session``; returns the number of messages sent."""
    rename = Keys(fleet).rename if fleet is not None else str
    tokens: dict[str, zenoh.LivelinessToken] = {}
    sent = 0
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
                session.put(rename(record.key), bytes.fromhex(record.data_hex))
            elif isinstance(record, tuple(PAYLOAD_TYPES.values())):
                session.put(rename(m.topic), encode(record))
            sent += 1
    finally:
        for token in tokens.values():
            token.undeclare()
    return sent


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
        sent = replay(rec, session, args.speed, fleet)
        heard = probe.matching_status.matching
    except KeyboardInterrupt:
        return 130
    finally:
        session.close()
    print(f"replayed {sent} messages from {args.recording}"
          + ("" if rec.complete else " (recording ends early: recorder was killed)")
          + ("" if heard else " - no subscriber was there at the end"))
    return 0
