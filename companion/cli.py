"""``companion``: the flight-companion daemon's command line.

``companion run --config FLEET.toml --vehicle ID`` flies vehicle ID of the fleet file;
``companion check --config FLEET.toml [--vehicle ID]`` only validates the config.
``companion monitor --fleet NAME`` watches a fleet (table, ``--once --json``, ``--record``, ``--web``).
``companion pki init|issue ROLE --dir DIR`` makes the bus's credentials (README "Security").
Exit codes: 0 clean stop, 1 the vehicle could not be set up, 2 a bad config (nothing flew).
"""

from __future__ import annotations

import argparse
import asyncio
import sys

from .config import ConfigError, load_config, read_fleet_file
from .logs import event, setup
from . import pki_cli
from .monitor import cli as monitor_cli


def _load(args: argparse.Namespace, vehicle: int) -> int:
    load_config(args.config, vehicle)
    return 0


def _check(args: argparse.Namespace) -> int:
    if args.vehicle is not None:
        return _load(args, args.vehicle)
    fleet = read_fleet_file(args.config)
    for entry in fleet.vehicles:
        _load(args, entry.id)
    print(f"{args.config}: ok ({len(fleet.vehicles)} vehicles)")
    return 0


def _run(args: argparse.Namespace) -> int:
    from .daemon import run

    config = load_config(args.config, args.vehicle)
    log = setup(f"companion.{args.vehicle}")
    event(log, "config_loaded", path=args.config, vehicle=args.vehicle)
    return asyncio.run(run(config))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="companion", description="The flight companion: fly one vehicle of a formation, check a fleet file, watch a fleet.")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fly one vehicle of a fleet")
    run.add_argument("--config", required=True, help="fleet file (TOML, see config/fleet/)")
    run.add_argument("--vehicle", required=True, type=int, help="vehicle id in the fleet file")
    run.set_defaults(func=_run)
    check = sub.add_parser("check", help="validate a fleet file without flying")
    check.add_argument("--config", required=True)
    check.add_argument("--vehicle", type=int)
    check.set_defaults(func=_check)
    monitor = sub.add_parser("monitor", help="watch a fleet: live table, page, recording")
    monitor_cli.add_arguments(monitor)
    monitor.set_defaults(func=monitor_cli.main_from_args)
    pki = sub.add_parser("pki", help="credentials for the fleet bus: an authority, role certificates")
    pki_cli.add_arguments(pki)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
