"""``companion``: the flight-companion daemon's command line.

``companion run --config FLEET.toml --vehicle ID`` flies vehicle ID of the fleet file
(``--vehicles 0-7``: several, each its own daemon and MAVLink link, in one process);
``companion check --config FLEET.toml [--vehicle ID]`` only validates the config.
``companion monitor --fleet NAME`` watches a fleet (table, ``--once --json``, ``--record``, ``--web``).
``companion pki init|issue ROLE --dir DIR`` makes the bus's credentials (README "Security").
``companion mission go|hold|resume|land|abort --config FLEET.toml`` commands a live flight.
Exit codes: 0 clean stop, 1 the vehicle could not be set up, 2 a bad config (nothing flew).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
import threading
import time
from collections.abc import Coroutine
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from . import mission_cli, package_version, pki_cli
from .config import ConfigError, Mission, listen_warnings, load_config, load_operator_zenoh, read_fleet_file
from .logs import event, setup
from .monitor import cli as monitor_cli


def _check(args: argparse.Namespace) -> int:
    """Exit 2 on the first problem; 0 otherwise, with a warning on stderr for each setting that
    flies but exposes more than it may need to (a non-loopback listen on a secured bus)."""
    ids = [args.vehicle] if args.vehicle is not None \
        else [entry.id for entry in read_fleet_file(args.config).vehicles]
    told: set[str] = set()
    for vehicle in ids:
        for warning in listen_warnings(load_config(args.config, vehicle).zenoh):
            if warning not in told:
                told.add(warning)
                print(f"companion: warning: {args.config} (vehicle {vehicle}): {warning}",
                      file=sys.stderr)
    if args.vehicle is None and read_fleet_file(args.config).operator.zenoh:
        load_operator_zenoh(args.config)  # `companion mission`'s bus: checked as well
    if args.vehicle is None:
        print(f"{args.config}: ok ({len(ids)} vehicles" + (f", {len(told)} warnings)" if told else ")"))
    return 0


def _vehicles(text: str) -> list[int]:
    from .pack import parse_vehicles

    try:
        return parse_vehicles(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _run(args: argparse.Namespace) -> int:
    if args.vehicle is not None:
        from .daemon import run

        config = load_config(args.config, args.vehicle)
        log = setup(f"companion.{args.vehicle}")
        event(log, "config_loaded", path=args.config, vehicle=args.vehicle)
        return _fly(run(config), log)
    from .pack import run_pack

    configs = [load_config(args.config, vehicle) for vehicle in args.vehicles]
    log = setup("companion.pack")
    event(log, "config_loaded", path=args.config, vehicles=args.vehicles)
    return _fly(run_pack(configs), log)


#: How long the exit waits for MAVSDK calls still running in threads.
EXIT_GRACE_S = 3.0


def _fly(main: Coroutine[Any, Any, int], log: logging.Logger) -> int:
    """Run the daemon(s) to their end, then exit even if a MAVSDK call is stuck in a thread.

    MAVSDK's asyncio wrapper runs its blocking calls (offboard start, commands) in the loop's
    default executor, and one whose vehicle vanished mid-call may never return: asyncio.run,
    and the interpreter's exit after it, would wait for that thread for good, a companion that
    never exits on SIGTERM. So the executor is not waited for; a thread still running
    ``EXIT_GRACE_S`` after the daemons stopped is named and the process exits anyway."""
    executor = ThreadPoolExecutor(thread_name_prefix="companion-mavsdk")
    loop = asyncio.new_event_loop()
    asyncio.set_event_loop(loop)
    loop.set_default_executor(executor)
    try:
        code = loop.run_until_complete(main)
    finally:
        try:
            tasks = asyncio.all_tasks(loop)
            for task in tasks:
                task.cancel()
            if tasks:
                loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            executor.shutdown(wait=False, cancel_futures=True)
            asyncio.set_event_loop(None)
            loop.close()
    deadline = time.monotonic() + EXIT_GRACE_S
    for thread in threading.enumerate():
        if thread is not threading.main_thread() and not thread.daemon:
            thread.join(max(0.0, deadline - time.monotonic()))
    stuck = [t.name for t in threading.enumerate()
             if t is not threading.main_thread() and not t.daemon and t.is_alive()]
    if stuck:
        event(log, "exit_forced", logging.WARNING, threads=stuck, code=code,
              why=f"MAVSDK calls still blocked {EXIT_GRACE_S:g} s after the daemons stopped "
              "(a vehicle gone mid-command); exiting without them")
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


_RUN_EPILOG = f"""\
setup: connects to the vehicle's PX4 (MAVLink), waits for its health and a position fix,
takes off to mission.takeoff_alt_m and starts offboard; each step waits at most
mission.setup_timeout_s (default {Mission().setup_timeout_s:g} s). With mission.wait_for_go (default) it then hovers at
its start, status "ready", until the fleet's mission go, and flies.

exit codes:
  0  stopped by SIGINT/SIGTERM (offboard stopped: PX4 holds)
  1  the vehicle (with --vehicles: one of them) could not be set up within
     mission.setup_timeout_s, or its daemon failed (see the log's why)
  2  bad config or arguments: nothing flew
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion",
        description="The flight companion: fly one vehicle of a formation, check a fleet file, watch a fleet.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fly one vehicle of a fleet",
                         description="Fly vehicle ID of a fleet file: one companion per PX4.",
                         epilog=_RUN_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("--config", required=True, help="fleet file (TOML, see config/fleet/)")
    which = run.add_mutually_exclusive_group(required=True)
    which.add_argument("--vehicle", type=int, help="vehicle id in the fleet file")
    which.add_argument("--vehicles", type=_vehicles, metavar="IDS",
                       help="several vehicles in one process (0-7, or 0,2,5-6): one asyncio "
                            "loop and Zenoh session; each its own daemon and MAVLink link, its "
                            "own decisions; one failing leaves the others flying")
    run.set_defaults(func=_run)
    check = sub.add_parser("check", help="validate a fleet file without flying",
                           description="Validate a fleet file as `companion run` would, for every "
                                       "vehicle (or one), without connecting to anything. "
                                       "Exit 0: valid; 2: the first problem, naming the key.")
    check.add_argument("--config", required=True, help="fleet file (TOML, see config/fleet/)")
    check.add_argument("--vehicle", type=int,
                       help="check only this vehicle's merged config (default: every vehicle)")
    check.set_defaults(func=_check)
    monitor = sub.add_parser("monitor", help="watch a fleet: live table, page, recording",
                             description="Watch a fleet (or, without --fleet, every fleet) "
                                         "from any machine that reaches the bus (it only "
                                         "listens). Exit 2: bad arguments or setup.")
    monitor_cli.add_arguments(monitor)
    monitor.set_defaults(func=monitor_cli.main_from_args)
    mission = sub.add_parser("mission", help="command a live flight: go, hold, resume, land, abort",
                             description=mission_cli.__doc__.split("\n\n", 1)[1],
                             formatter_class=argparse.RawDescriptionHelpFormatter)
    mission_cli.add_arguments(mission)
    mission.set_defaults(func=mission_cli.main_from_args)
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
