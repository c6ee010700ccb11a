"""`fleet-sim vehicles` / `python -m sim.emulator`: run N emulated PX4 vehicles.

The `fleet-sim` entry point (sim/cli.py) owns the top-level parser; it calls
build_arg_parser() on its `vehicles` sub-parser and main_from_args() to run.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys

from .fleet import Fleet, PortBases
from .geo import PX4_SITL_HOME, GeoPoint
from .scenario import load_starts


def _home(text: str) -> GeoPoint:
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("expected LAT,LON,ALT") from None
    return GeoPoint(lat, lon, alt)


def build_arg_parser(parser: argparse.ArgumentParser) -> None:
    """Add the emulator's options to parser."""
    d = PortBases()
    h = PX4_SITL_HOME
    parser.add_argument("--count", type=int, default=None,
                        help="number of vehicles (default: the scenario's, else 1)")
    parser.add_argument("--scenario", help="scenario file: vehicle i stands below its start "
                        "(the count defaults to the scenario's)")
    parser.add_argument("--home", type=_home, default=h,
                        help=f"world origin LAT,LON,ALT (default PX4 SITL home {h.lat_deg},{h.lon_deg},{h.alt_m})")
    parser.add_argument("--api-bind-base", type=int, default=d.api_bind, help="API link bind port base (14580)")
    parser.add_argument("--api-remote-base", type=int, default=d.api_remote,
                        help="API link remote port base, where MAVSDK listens (14540)")
    parser.add_argument("--gcs-bind-base", type=int, default=d.gcs_bind, help="GCS link bind port base (18570)")
    parser.add_argument("--gcs-remote-port", type=int, default=d.gcs_remote, help="GCS remote port (14550)")
    parser.add_argument("--no-gcs", action="store_true", help="do not open the GCS links")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="override a PX4 parameter on every vehicle (repeatable)")
    parser.add_argument("--seed", type=int, default=0, help="seed for wind and sensor noise")
    parser.add_argument("--log-level", default="INFO", type=str.upper,
                        choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"),
                        help="logging level (default INFO)")


def _params(pairs: list[str]) -> dict[str, float]:
    out = {}
    for pair in pairs:
        name, _, value = pair.partition("=")
        out[name.strip()] = float(value)
    return out


async def _serve(fleet: Fleet) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with fleet:
        for line in fleet.describe():
            print(line, flush=True)
        await stop.wait()


def main_from_args(args: argparse.Namespace) -> int:
    """Run until Ctrl-C or SIGTERM; 0 on a clean stop, 2 on bad arguments or busy ports."""
    logging.basicConfig(level=getattr(logging, args.log_level),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        starts = load_starts(args.scenario) if args.scenario else None
        count = args.count or len(starts or []) or 1
        ports = PortBases(args.api_bind_base, args.api_remote_base, None if args.no_gcs else args.gcs_bind_base,
                          args.gcs_remote_port)
        fleet = Fleet(count, ports, starts, home=args.home, params=_params(args.param), seed=args.seed)
    except (OSError, ValueError, KeyError) as exc:
        print(f"fleet-sim vehicles: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(_serve(fleet))
    except OSError as exc:
        print(f"fleet-sim vehicles: cannot bind: {exc}", file=sys.stderr)
        return 2
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.emulator", description=__doc__)
    build_arg_parser(parser)
    return main_from_args(parser.parse_args(argv))
