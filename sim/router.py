"""``fleet-sim router``: a standalone Zenoh router for a fleet's bus.

A process of its own so that nothing else dies with it: companions and mission control are
peers connected to it, they notice its loss at once (``bus_lost``), keep avoiding on what
they last heard, and rejoin a router restarted on the same endpoint within a second or so.
Mode router, multicast scouting off, explicit endpoints; runs until SIGTERM, SIGINT or SIGHUP
and exits 0.
"""

from __future__ import annotations

import argparse
import os
import signal
import threading
from collections.abc import Callable
from pathlib import Path

import zenoh

from companion.bus import zenoh_config
from companion.config import ConfigError, ZenohSettings, check_zenoh
from companion.logs import event, setup
from companion.pki import PkiError
from companion.security import ROUTER_ROLE, add_credential_arguments, role_settings

from .tether import parent_gone

__all__ = ["add_arguments", "serve", "main_from_args", "set_on_signals", "STOP_SIGNALS"]

CLOSE_GRACE_S = 5.0
#: The signals every fleet-sim process treats as "stop cleanly".
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def set_on_signals(stop: threading.Event, note: Callable[[int], None] = lambda signum: None) -> None:
    """Every stop signal calls ``note(signum)`` and sets ``stop``, once. Why once: a handler
    runs in the main thread between two bytecodes, so a second signal arriving while the first
    handler is inside ``Event.set`` (holding its lock) would wait forever for that lock: seen
    when a SIGKILLed runner's children got two stop signals at once and mission control hung."""
    signalled: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        if signalled:
            return
        signalled.append(signum)
        note(signum)
        stop.set()

    for sig in STOP_SIGNALS:
        signal.signal(sig, on_signal)


def settings(listen: list[str], connect: list[str], credentials: Path | None = None,
             role: str = ROUTER_ROLE, airspace: bool = False) -> ZenohSettings:
    """The endpoints of ``role`` (with its credentials from ``credentials``, a `companion pki`
    folder; None: insecure; ``airspace``: on a bus shared by fleets), checked like a fleet
    file's ``[zenoh]`` (exit 2 if malformed)."""
    import msgspec

    try:
        checked = msgspec.convert({"listen": listen, "connect": connect}, ZenohSettings)
        settings = msgspec.structs.replace(role_settings(credentials, role), listen=checked.listen,
                                           connect=checked.connect, airspace=airspace)
    except PkiError as exc:
        raise ConfigError(f"fleet-sim: --credentials: {exc}") from exc
    except msgspec.ValidationError as exc:
        raise ConfigError(f"fleet-sim router: {exc} (endpoints look like tcp/127.0.0.1:7447)"
                          .replace("$.listen", "--listen").replace("$.connect", "--connect")) from exc
    problems = check_zenoh(settings)
    if problems:
        raise ConfigError("fleet-sim: " + "; ".join(problems).replace("$.zenoh.", "--"))
    return settings


def serve(listen: list[str], connect: list[str], stop: threading.Event | None = None,
          credentials: Path | None = None, fleet: str = "", members: list[int] = (),
          airspace: bool = False, admit: list[str] = ()) -> int:
    """Run a router on ``listen`` (chained to ``connect``) until a stop signal or ``stop``;
    secured with ``credentials`` and the access control of ``fleet`` with these ``members``
    (``airspace``: and of the fleets in ``admit``, which share it)."""
    checked = settings(listen, connect, credentials, airspace=airspace)  # bad endpoints: exit 2 before anything starts
    log = setup("fleet-sim.router")
    stop = stop or threading.Event()
    set_on_signals(stop)
    session = zenoh.open(zenoh_config(checked, "router", fleet, members, admit))
    event(log, "router_started", listen=listen, connect=connect, zid=str(session.info.zid()))
    why = "signal"
    try:
        while not stop.wait(0.5):
            if parent_gone():
                why = "the runner that started it is gone"
                break
    finally:
        # A close that hangs (peers dying at the same moment) must not keep the port or the
        # process: give it CLOSE_GRACE_S, then leave anyway.
        closer = threading.Thread(target=session.close, daemon=True)
        closer.start()
        closer.join(CLOSE_GRACE_S)
        event(log, "router_stopped", why=why, closed=not closer.is_alive())
    if closer.is_alive():
        os._exit(0)
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", required=True, metavar="ENDPOINT",
                        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="another router to chain to (repeatable)")
    parser.add_argument("--fleet", default="", help="the fleet whose keys its access control "
                        "guards (default: none but the --admit fleets': an airspace's router)")
    parser.add_argument("--vehicles", type=_ids, default=[], metavar="ID,ID,...",
                        help="the fleet's vehicle ids (each vehicle-<id> may publish its own keys)")
    add_credential_arguments(parser)


def _ids(text: str) -> list[int]:
    try:
        ids = [int(x) for x in text.split(",") if x]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected ids like 0,1,2, got {text!r}") from exc
    if any(i < 0 for i in ids):
        raise argparse.ArgumentTypeError(f"ids are >= 0, got {text!r}")
    return ids


def main_from_args(args: argparse.Namespace) -> int:
    return serve(args.listen, args.connect, credentials=args.credentials, fleet=args.fleet,
                 members=args.vehicles, airspace=args.airspace, admit=args.admit)
