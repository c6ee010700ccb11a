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

import zenoh

from companion.bus import zenoh_config
from companion.config import ConfigError, ZenohSettings
from companion.logs import event, setup

from .tether import parent_gone

__all__ = ["add_arguments", "serve", "main_from_args", "STOP_SIGNALS"]

CLOSE_GRACE_S = 5.0
#: The signals every fleet-sim process treats as "stop cleanly".
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def settings(listen: list[str], connect: list[str]) -> ZenohSettings:
    """The router's endpoints, checked like a fleet file's ``[zenoh]`` (exit 2 if malformed)."""
    import msgspec

    try:
        return msgspec.convert({"listen": listen, "connect": connect}, ZenohSettings)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"fleet-sim router: {exc} (endpoints look like tcp/127.0.0.1:7447)"
                          .replace("$.listen", "--listen").replace("$.connect", "--connect"))


def serve(listen: list[str], connect: list[str], stop: threading.Event | None = None) -> int:
    """Run a router on ``listen`` (chained to ``connect``) until a stop signal or ``stop``."""
    checked = settings(listen, connect)  # bad endpoints: exit 2 before anything starts
    log = setup("fleet-sim.router")
    stop = stop or threading.Event()
    for sig in STOP_SIGNALS:
        signal.signal(sig, lambda signum, frame: stop.set())
    session = zenoh.open(zenoh_config(checked, mode="router"))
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


def main_from_args(args: argparse.Namespace) -> int:
    return serve(args.listen, args.connect)
