"""``companion monitor``: watch a fleet from any machine that reaches its bus.

``companion monitor --fleet NAME [--mode client --connect tcp/HOST:PORT]`` shows the live
table; ``--once [--json]`` prints one snapshot and exits (for scripts); ``--record FILE.mcap``
records the bus; ``--web HOST:PORT`` also serves the page. ``--config FLEET.toml`` takes the
fleet name, Zenoh endpoints and limits from a fleet file; flags override it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

from companion.argtypes import bounded_float
from companion.config import (ConfigError, FleetFile, ZenohSettings, check_zenoh, load_config,
                              load_fleet_zenoh)


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The Zenoh/fleet options shared by ``companion monitor`` and ``fleet-sim replay``."""
    bus = parser.add_argument_group("bus")
    bus.add_argument("--config", help="fleet file: fleet name, [zenoh] and limits (flags override)")
    bus.add_argument("--fleet", help="fleet name (key prefix fleet/NAME/)")
    bus.add_argument("--mode", choices=("peer", "client"),
                     help="Zenoh mode (default: the fleet file's, else peer)")
    bus.add_argument("--connect", action="append", metavar="ENDPOINT",
                     help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    bus.add_argument("--listen", action="append", metavar="ENDPOINT",
                     help="endpoint to listen on, peer mode (repeatable)")
    bus.add_argument("--multicast-scouting", action="store_true", default=None,
                     help="find peers by multicast (off by default: explicit endpoints)")
    bus.add_argument("--tls-ca", metavar="PEM", help="the fleet authority's certificate")
    bus.add_argument("--tls-certificate", metavar="PEM",
                     help="this process's certificate (e.g. pki/replay.pem for a replay)")
    bus.add_argument("--tls-private-key", metavar="PEM", help="its private key")
    bus.add_argument("--insecure", action="store_true", default=None,
                     help="no credentials, no access control (plain tcp/ endpoints; warned)")


def fleet_defaults(args: argparse.Namespace) -> dict[str, Any]:
    """The fleet file's view of the bus and limits (empty without ``--config``)."""
    if not args.config:
        return {}
    import msgspec

    try:
        fleet = msgspec.toml.decode(Path(args.config).read_bytes(), type=FleetFile)
    except (OSError, msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ConfigError(f"{args.config}: {exc}") from exc
    config = load_config(args.config, min(v.id for v in fleet.vehicles))
    return {"fleet": config.fleet.name, "zenoh": load_fleet_zenoh(args.config),
            "members": config.members, "d_safe_m": config.limits.d_safe_m,
            "v_max": config.limits.v_max, "accel_max": config.limits.accel_max,
            "stale_after_s": config.control.staleness_s, "forget_s": config.control.forget_s}


def bus_settings(args: argparse.Namespace, defaults: dict[str, Any]) -> tuple[str | None, ZenohSettings]:
    """Fleet name and Zenoh settings: flags over the fleet file over the defaults."""
    import msgspec

    base: ZenohSettings = defaults.get("zenoh", ZenohSettings())
    changes = {k: v for k, v in (("mode", args.mode), ("connect", args.connect),
                                 ("listen", args.listen),
                                 ("multicast_scouting", args.multicast_scouting),
                                 ("tls_ca", args.tls_ca), ("tls_certificate", args.tls_certificate),
                                 ("tls_private_key", args.tls_private_key),
                                 ("insecure", args.insecure)) if v is not None}
    if args.insecure:
        changes.update(tls_ca="", tls_certificate="", tls_private_key="")
    settings = msgspec.structs.replace(base, **changes)
    problems = check_zenoh(settings)
    if problems:
        raise ConfigError("; ".join(p.replace("$.zenoh.", "--").replace("_", "-") for p in problems))
    if settings.mode == "client" and not settings.connect:
        raise ConfigError("client mode needs --connect ENDPOINT")
    return args.fleet or defaults.get("fleet"), settings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument("--once", action="store_true", help="print one snapshot and exit")
    parser.add_argument("--json", action="store_true", help="with --once: the snapshot as JSON")
    parser.add_argument("--wait-s", type=bounded_float(0.0, 600.0), default=1.0,
                        help="with --once: listen this long before the snapshot (default 1)")
    parser.add_argument("--record", metavar="FILE.mcap", help="record the bus into an MCAP file")
    parser.add_argument("--web", metavar="HOST:PORT", help="also serve the live page here")
    parser.add_argument("--no-table", action="store_true",
                        help="no terminal table (e.g. only --web or --record)")
    parser.add_argument("--refresh-hz", type=bounded_float(0.0, 100.0, above=True), default=4.0, help="view refresh rate (default 4)")
    parser.add_argument("--d-safe-m", type=bounded_float(0.0, 100.0, above=True),
                        help="vehicle separation limit for the neighbour clearance (default: "
                             "the fleet file's, else 1)")
    parser.add_argument("--stale-after-s", type=bounded_float(0.0, 3600.0, above=True),
                        help="a vehicle this silent is stale (default: control.staleness_s, 1.5)")


def main_from_args(args: argparse.Namespace) -> int:
    defaults = fleet_defaults(args)
    fleet, settings = bus_settings(args, defaults)
    if not fleet:
        raise ConfigError("which fleet? --fleet NAME or --config FLEET.toml")
    if args.json and not args.once:
        raise ConfigError("--json needs --once (a live view is the table or --web)")
    return asyncio.run(_monitor(args, fleet, settings, defaults))


async def _monitor(args: argparse.Namespace, fleet: str, settings: ZenohSettings,
                   defaults: dict[str, Any]) -> int:
    from rich.console import Console
    from rich.live import Live

    from companion.plausibility import Plausibility

    from .discovery import BusSource
    from .model import FleetModel
    from .record import Recorder
    from .table import render
    from .web import WebView, parse_address

    loop = asyncio.get_running_loop()
    limits = (defaults.get("v_max", 20.0), defaults.get("accel_max", (3.0, 3.0, 3.0)))
    model = FleetModel(
        fleet,
        d_safe_m=args.d_safe_m if args.d_safe_m is not None else defaults.get("d_safe_m", 1.0),
        stale_after_s=args.stale_after_s if args.stale_after_s is not None
        else defaults.get("stale_after_s", 1.5),
        forget_s=defaults.get("forget_s", 10.0), plausibility=Plausibility(*limits))
    source = BusSource(model, settings, loop, defaults.get("members"))
    recorder = Recorder(Path(args.record), fleet, plausibility=Plausibility(*limits)
                        ).attach(source.session) if args.record else None
    web = WebView(*parse_address(args.web)) if args.web else None
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    console = Console()
    if web is not None:
        print(f"monitor page: {web.url}", file=sys.stderr, flush=True)
    try:
        if args.once:
            try:
                await asyncio.wait_for(stop.wait(), args.wait_s)
            except TimeoutError:
                pass
            snap = model.snapshot(time.time())
            if args.json:
                print(json.dumps(snap, indent=1))
            else:
                console.print(render(snap))
            return 0
        live = None if args.no_table else Live(console=console, auto_refresh=False)
        if live is not None:
            live.start()
        try:
            while not stop.is_set():
                snap = model.snapshot(time.time(), trails=web is not None)
                if web is not None:
                    web.publish(snap)
                if live is not None:
                    live.update(render(snap), refresh=True)
                try:
                    await asyncio.wait_for(stop.wait(), 1.0 / args.refresh_hz)
                except TimeoutError:
                    pass
        finally:
            if live is not None:
                live.stop()
        return 0
    finally:
        if recorder is not None:
            recorder.close()
            print(f"recorded {recorder.messages} messages into {args.record}", file=sys.stderr)
        if web is not None:
            web.close()
        source.close()
