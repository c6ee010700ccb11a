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
import sys
import time
from pathlib import Path

import zenoh

from companion.argtypes import bounded_float
from companion.bus import zenoh_config
from companion.keys import Keys
from companion.config import ConfigError
from companion.monitor.cli import add_bus_arguments, bus_settings, fleet_defaults
from companion.monitor.codec import PAYLOAD_TYPES, BadSample, Liveliness
from companion.monitor.record import Recording, read_recording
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
    parser.add_argument("--speed", type=bounded_float(0.0, 1000.0), default=1.0,
                        help="time scale: 1 recorded speed, 10 ten times faster, 0 no waiting")
    parser.add_argument("--wait-s", type=bounded_float(0.0, 600.0), default=1.0,
                        help="wait this long after connecting so subscribers are matched (default 1)")
    add_bus_arguments(parser)


def main_from_args(args: argparse.Namespace) -> int:
    try:
        fleet, settings = bus_settings(args, fleet_defaults(args))
    except ConfigError as exc:
        print(f"fleet-sim replay: {exc}", file=sys.stderr)
        return 2
    rec = read_recording(Path(args.recording))
    session = zenoh.open(zenoh_config(settings))
    try:
        time.sleep(args.wait_s)
        sent = replay(rec, session, args.speed, fleet)
    except KeyboardInterrupt:
        return 130
    finally:
        session.close()
    print(f"replayed {sent} messages from {args.recording}"
          + ("" if rec.complete else " (recording ends early: recorder was killed)"))
    return 0
