"""``companion monitor``: watch a fleet, or every fleet, from any machine that reaches the bus.

``companion monitor --fleet NAME [--mode client --connect tcp/HOST:PORT]`` shows the live
table; without ``--fleet`` (or ``--config``) it watches the airspace: every fleet that declares
tokens on the network, each vehicle with its fleet and formation; ``--once [--json]`` prints
one snapshot and exits (for scripts); ``--record FILE.mcap`` records the bus; ``--web HOST:PORT``
also serves the page. ``--config FLEET.toml`` takes the fleet name, Zenoh endpoints and limits from
a fleet file; flags override it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import re
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.config import (
    ConfigError,
    ZenohSettings,
    check_zenoh,
    formation_route,
    load_config,
    load_fleet_zenoh,
    read_fleet_file,
)
from companion.scenario import KEY_CHUNK_PATTERN

from .web import parse_address

if TYPE_CHECKING:  # imported when used: `companion run` need not load the monitor's parts
    from companion.plausibility import Plausibility

    from .discovery import BusSource
    from .model import FleetModel
    from .record import Recorder
    from .web import WebView

__all__ = ["add_arguments", "add_bus_arguments", "bus_settings", "fleet_defaults",
           "main_from_args"]


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The Zenoh/fleet options shared by ``companion monitor`` and ``fleet-sim replay``."""
    bus = parser.add_argument_group("bus")
    bus.add_argument("--config", help="fleet file: fleet name, [zenoh] and limits (flags override)")
    bus.add_argument("--fleet", help="fleet name (key prefix fleet/NAME/); the monitor "
                     "without one watches every fleet")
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
    fleet = read_fleet_file(args.config)
    if not fleet.vehicles:
        raise ConfigError(f"{args.config}: no [[vehicles]]: not a fleet file to watch")
    config = load_config(args.config, min(v.id for v in fleet.vehicles))
    from companion.bus import acl_members

    formations = {v.id: v.formation or "" for v in fleet.vehicles}
    planned = {name: len(formation_route(fleet, name, args.config).waypoints)
               for name in sorted(set(formations.values()))}
    return {"fleet": config.fleet.name, "zenoh": load_fleet_zenoh(args.config),
            "fleet_formations": formations, "planned_waypoints": planned,
            "fence": (config.fence.to_fence(), config.fence.from_px4),
            "members": acl_members(config), "d_safe_m": config.limits.d_safe_m,
            "v_max": config.limits.v_max, "accel_max": config.limits.accel_max,
            "stale_after_s": config.control.staleness_s, "forget_s": config.control.forget_s}


_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


def _check_endpoint(endpoint: str) -> None:
    """``proto/address``, with a port for the IP protocols (Zenoh would only log a bad one)."""
    proto, _, address = endpoint.partition("/")
    port = address.split("#", 1)[0].split("?", 1)[0].rpartition(":")[2]
    if not proto or not address or (proto in _IP_PROTOCOLS and not (
            port.isdigit() and int(port) <= 65535)):
        raise ConfigError(f"bad Zenoh endpoint {endpoint!r}: expected PROTO/HOST:PORT, "
                          "e.g. tcp/127.0.0.1:7447")


def bus_settings(args: argparse.Namespace, defaults: dict[str, Any]) -> tuple[str | None, ZenohSettings]:
    """Fleet name and Zenoh settings: flags over the fleet file over the defaults.

    Refuses (ConfigError) settings that can reach no one: client mode without an endpoint,
    or a peer that neither connects, listens nor scouts (it would hear nothing, and what it
    publishes would reach no one, while looking as if it worked)."""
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
    for endpoint in (*settings.connect, *settings.listen):
        _check_endpoint(endpoint)
    if settings.mode == "client" and not settings.connect:
        raise ConfigError("client mode needs --connect ENDPOINT (the Zenoh router)")
    if not (settings.connect or settings.listen or settings.multicast_scouting):
        raise ConfigError("no way to reach the fleet: give --connect ENDPOINT (a router or a "
                          "peer), --listen ENDPOINT (for peers to connect to), "
                          "--multicast-scouting, or --config FLEET.toml with a [zenoh] table")
    problems = check_zenoh(settings)
    if problems:
        raise ConfigError("; ".join(p.replace("$.zenoh.", "--").replace("_", "-") for p in problems))
    if args.fleet is not None and not re.fullmatch(KEY_CHUNK_PATTERN, args.fleet):
        raise ConfigError(f"--fleet {args.fleet!r}: a fleet name is 1-64 letters, digits, "
                          "'_', '.', '-' (a Zenoh key chunk, never a wildcard)")
    return args.fleet or defaults.get("fleet"), settings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument("--once", action="store_true", help="print one snapshot and exit")
    parser.add_argument("--json", action="store_true", help="with --once: the snapshot as JSON")
    parser.add_argument("--wait-s", type=float, default=1.0,
                        help="with --once: listen this long before the snapshot (default 1)")
    parser.add_argument("--record", metavar="FILE.mcap", help="record the bus into an MCAP file")
    parser.add_argument("--web", metavar="[HOST:]PORT",
                        help="also serve the live page here (a bare PORT: loopback only; any "
                             "other address warns and serves only with the printed token)")
    parser.add_argument("--no-table", action="store_true",
                        help="no terminal table (e.g. only --web or --record)")
    parser.add_argument("--refresh-hz", type=float, default=4.0, help="view refresh rate (default 4)")
    parser.add_argument("--d-safe-m", type=float,
                        help="vehicle separation limit for the neighbour clearance (default: "
                             "the fleet file's, else 1)")
    parser.add_argument("--stale-after-s", type=float,
                        help="a vehicle this silent is stale (default: control.staleness_s, 1.5)")


def _positive(name: str, value: float | None, allow_zero: bool = False) -> None:
    if value is not None and not (math.isfinite(value) and (value >= 0 if allow_zero else value > 0)):
        raise ConfigError(f"{name} must be a finite number {'>= 0' if allow_zero else '> 0'}, "
                          f"got {value}")


def main_from_args(args: argparse.Namespace) -> int:
    """Check every argument, then open the page, the recording and the bus, in that order:
    a bad address, an unwritable file or an unreachable router is exit 2 with the reason, and
    whatever was already open is closed again (no session or thread left running)."""
    defaults = fleet_defaults(args)
    fleet, settings = bus_settings(args, defaults)  # no fleet: every fleet (the airspace)
    if args.json and not args.once:
        raise ConfigError("--json needs --once (a live view is the table or --web)")
    _positive("--refresh-hz", args.refresh_hz)
    _positive("--wait-s", args.wait_s, allow_zero=True)
    _positive("--d-safe-m", args.d_safe_m)
    _positive("--stale-after-s", args.stale_after_s)
    if args.once and (args.web or args.record):
        raise ConfigError("--once prints one snapshot and exits: no --web or --record with it")
    if args.record and Path(args.record).is_dir():
        raise ConfigError(f"--record {args.record}: is a directory; give a file name (FILE.mcap)")
    try:
        address = parse_address(args.web) if args.web else None
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    return asyncio.run(_monitor(args, fleet, settings, defaults, address))


class _Opened:
    """What the monitor opened, closed in the safe order: the recorder's subscribers before
    the session they live on, then the page, then the session."""

    def __init__(self) -> None:
        self.web: WebView | None = None
        self.recorder: Recorder | None = None
        self.source: BusSource | None = None

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
        if self.web is not None:
            self.web.close()
        if self.source is not None:
            self.source.close()


def _gate(fleet: str | None, defaults: dict[str, Any]) -> Plausibility:
    """The plausibility gate: fleet ``fleet``'s states by the fleet file's limits (else
    PX4-ish ones), every other fleet's by an intruder's (:mod:`companion.plausibility`)."""
    from companion.plausibility import Plausibility

    return Plausibility(defaults.get("v_max", 20.0), defaults.get("accel_max", (3.0, 3.0, 3.0)),
                        fleet or "")


def _open(args: argparse.Namespace, fleet: str | None, settings: ZenohSettings,
          address: tuple[str, int] | None, model: FleetModel,
          loop: asyncio.AbstractEventLoop, defaults: dict[str, Any]) -> _Opened:
    import zenoh

    from .discovery import BusSource
    from .record import Recorder
    from .web import WebView

    opened = _Opened()
    step = ""
    try:
        if address is not None:
            step = f"serve the page on {args.web}"
            opened.web = WebView(*address)
        if args.record:
            step = f"record into {args.record}"
            opened.recorder = Recorder(Path(args.record), fleet,
                                       plausibility=_gate(fleet, defaults))
        step = f"join the fleet's bus ({settings.mode}, connect {settings.connect or '-'})"
        opened.source = BusSource(model, settings, loop, defaults.get("members"))
        if opened.recorder is not None:
            opened.recorder.attach(opened.source.session)
    except (OSError, zenoh.ZError) as exc:
        opened.close()
        if opened.recorder is not None:  # it heard nothing: no empty file left behind
            opened.recorder.path.unlink(missing_ok=True)
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ConfigError(f"cannot {step}: {reason}") from exc
    return opened


async def _monitor(args: argparse.Namespace, fleet: str | None, settings: ZenohSettings,
                   defaults: dict[str, Any], address: tuple[str, int] | None) -> int:
    from rich.console import Console
    from rich.live import Live

    from .model import FleetModel
    from .table import render_screen

    loop = asyncio.get_running_loop()
    model = FleetModel(
        fleet,
        d_safe_m=args.d_safe_m if args.d_safe_m is not None else defaults.get("d_safe_m", 1.0),
        stale_after_s=args.stale_after_s if args.stale_after_s is not None
        else defaults.get("stale_after_s", 1.5),
        forget_s=defaults.get("forget_s", 10.0), plausibility=_gate(fleet, defaults),
        planned_waypoints=defaults.get("planned_waypoints") if fleet == defaults.get("fleet") else None,
        fleet_formations=defaults.get("fleet_formations") if fleet == defaults.get("fleet") else None,
        fleet_fence=defaults.get("fence") if fleet == defaults.get("fleet") else None)
    opened = _open(args, fleet, settings, address, model, loop, defaults)
    web, recorder = opened.web, opened.recorder
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    console = Console()
    if web is not None:
        if not web.loopback:
            print(f"monitor: warning: --web {args.web} serves the fleet's live positions beyond "
                  "this machine; only requests with the token below are served (plain HTTP: "
                  "anyone who can read the network's traffic can read the token; prefer "
                  "loopback and an SSH tunnel)", file=sys.stderr, flush=True)
        print(f"monitor page: {web.url}", file=sys.stderr, flush=True)
    # Said once the subscriptions are declared: what is put from now on is heard (scripts and
    # tests wait for this line rather than guess a start-up time).
    print(f"monitor: listening to {'fleet ' + fleet if fleet else 'every fleet'}",
          file=sys.stderr, flush=True)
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
                console.print(render_screen(snap))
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
                    live.update(render_screen(snap), refresh=True)
                try:
                    await asyncio.wait_for(stop.wait(), 1.0 / args.refresh_hz)
                except TimeoutError:
                    pass
        finally:
            if live is not None:
                live.stop()
        return 0
    finally:
        opened.close()
        if recorder is not None:
            print(f"recorded {recorder.messages} messages into {args.record}", file=sys.stderr)
