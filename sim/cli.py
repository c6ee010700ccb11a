"""``fleet-sim``: the simulation side's one command.

``fleet-sim offline SCENARIO --out DIR`` flies a scenario in the offline numerical simulator and
writes ``summary.json``, ``trajectory.csv`` and the figures. ``fleet-sim vehicles --count N``
runs N PX4-SITL-style emulated vehicles. ``fleet-sim report FLIGHT.mcap --out DIR`` judges a
recording (``companion monitor --record``, or a run's ``flight.mcap``) the same way;
``fleet-sim replay FLIGHT.mcap`` puts it back on the bus. ``fleet-sim run`` is made of
``fleet-sim router`` (the fleet's Zenoh router), the emulator, the companions and
``fleet-sim mission`` (obstacles, the go, the recording and the summary), each a process;
they run on their own too (e.g. one container each). Exit codes: 0 no collision and all
arrived, 1 otherwise, 2 bad input (the key or flag is named).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion import package_version
from companion.argtypes import bounded_float
from companion.catalog import bundled_names
from companion.config import ConfigError
from companion.scenario import ScenarioError, load_scenario

from . import delayproxy as delay_proxy_cli
from . import mission as mission_cli
from . import replay as replay_cli
from . import router as router_cli
from .emulator import cli as emulator_cli
from .progress import progress_bar
from .runner import PACKED_VEHICLES_PER_PROCESS

if TYPE_CHECKING:
    from .runner import RunOptions


def _print_wrote(out: str, with_figures: str, without_figures: str) -> None:
    """What was written; says so when the figures were skipped for want of matplotlib."""
    from .outputs import FIGURES_NEED, figures_available

    if figures_available():
        print(f"wrote {out}/{with_figures}")
    else:
        print(f"wrote {out}/{without_figures}")
        print(f"fleet-sim: no figures: {FIGURES_NEED}", file=sys.stderr)


def _endpoint(text: str) -> str:
    """A Zenoh endpoint like tcp/127.0.0.1:7447 (argparse says exit 2 otherwise)."""
    import re

    from companion.config import ENDPOINT_PATTERN

    if not re.match(ENDPOINT_PATTERN, text):
        raise argparse.ArgumentTypeError(f"expected an endpoint like tcp/127.0.0.1:7447, got {text!r}")
    return text


def _offline(args: argparse.Namespace) -> int:
    from .offline import run_offline
    from .outputs import write_outputs

    scenario = load_scenario(args.scenario)
    if args.no_avoidance:
        import msgspec

        scenario = msgspec.structs.replace(
            scenario, scenario=msgspec.structs.replace(scenario.scenario, avoidance=False))
    airframe = None
    if args.airframe != "point-mass":
        from .airframe import AIRFRAMES, with_response_model

        airframe = AIRFRAMES[args.airframe]
        if not args.no_response_model:
            scenario = with_response_model(scenario, airframe)
    if airframe is not None and scenario.routes:
        print("fleet-sim offline: --airframe does not fly [[routes]] yet (each vehicle would fly "
              "straight to its last slot); fly the routed scenario on the point mass (the "
              "default)", file=sys.stderr)
        return 2
    with progress_bar(scenario) as progress:
        result = run_offline(scenario, progress, airframe)
    summary = write_outputs(result.track, Path(args.out), scenario.name,
                            scenario.limits.d_safe_m, scenario.scenario.arrival_radius_m,
                            result.timing, figures=not args.no_figures)
    brief = {k: summary[k] for k in ("scenario", "collisions", "min_obstacle_clearance_m",
                                     "min_separation_m", "all_arrived", "timing")}
    print(json.dumps(brief))
    if args.no_figures:
        print(f"wrote {args.out}/summary.json and trajectory.csv")
    else:
        _print_wrote(args.out, "summary.json, trajectory.csv and figures",
                     "summary.json and trajectory.csv")
    return 0 if summary["collisions"] == 0 and summary["all_arrived"] else 1


def _vehicles_per_process(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"must be in [1, 255], got {value}")
    return value


def _run_options(args: argparse.Namespace) -> RunOptions:
    from .runner import RunOptions

    return RunOptions(obstacle_rate_hz=args.obstacle_rate_hz, obstacle_delay_s=args.obstacle_delay_s,
                      avoidance=False if args.no_avoidance else None, show=args.show,
                      connect=getattr(args, "connect", None),
                      insecure=getattr(args, "insecure", False), pki=getattr(args, "pki", None),
                      admit=list(getattr(args, "admit", None) or []),
                      vehicles_per_process=getattr(args, "vehicles_per_process", 1),
                      px4_sitl=getattr(args, "px4_sitl", None),
                      emulator_params=dict(getattr(args, "px4_param", None) or []),
                      obstacles=getattr(args, "obstacles", "scenario"),
                      adsb_rate_hz=getattr(args, "adsb_rate_hz", 1.0),
                      adsb_noise_m=getattr(args, "adsb_noise_m", 0.0),
                      adsb_drop=getattr(args, "adsb_drop", 0.0))


def _hold_options(hold_s: float, duration_s: float) -> dict[str, object]:
    """``--hold-s S``: S more seconds of flight after the scenario's duration, the fleet told
    to ``hold`` (offboard, still avoiding) when the duration ends, and no vehicle landing on
    arrival meanwhile, so ``companion mission ... --config OUT/fleet.toml`` can be tried."""
    if not hold_s:
        return {}
    from .runner import LiveRun

    def hold(run: LiveRun) -> None:
        from companion.mission_cli import fleet_target, open_commander, send_command

        try:
            commander = open_commander(fleet_target(run.fleet_file))
        except Exception as exc:  # noqa: BLE001  (config or bus) said; the flight goes on
            print(f"fleet-sim run: --hold-s: could not command the hold: {exc}", file=sys.stderr)
            return
        try:
            _, answers = send_command(commander, "hold", [])
        finally:
            commander.close()
            commander.session.close()
        print(f"fleet-sim run: the scenario's part is over; the fleet holds {hold_s:g} s more "
              f"(still avoiding): companion mission ACTION --config {run.fleet_file}",
              file=sys.stderr)
        for answer in answers:
            print(f"  {answer.line()}", file=sys.stderr)

    return {"extra_time_s": hold_s, "mission": {"on_arrival": "hold"},
            "schedule": [(duration_s, hold)]}


def _run(args: argparse.Namespace) -> int:
    from .px4sitl import Px4SitlError
    from .runner import LiveRun

    try:
        scenario = load_scenario(args.scenario)
        options = replace(_run_options(args),
                          **_hold_options(args.hold_s, scenario.scenario.duration_s))
        run = LiveRun(scenario, Path(args.out), options)
    except Px4SitlError as exc:  # --px4-sitl names no runnable PX4 SITL
        print(f"fleet-sim run: --px4-sitl: {exc}", file=sys.stderr)
        return 2
    return _judged(run.run(), args.out)


def _px4_param(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` of --px4-param."""
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = float("nan")
    if not sep or not name or number != number or number in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"expected NAME=NUMBER (e.g. COM_OF_LOSS_T=1), "
                                         f"got {text!r}")
    return name, int(number) if number.is_integer() and "." not in value else number


def _hosts(args: argparse.Namespace) -> int:
    from .hosts import HostsOptions, NetnsError, run_hosts

    scenario = load_scenario(args.scenario)
    try:
        summary = run_hosts(scenario, Path(args.out), _run_options(args),
                            HostsOptions(args.delay_ms, args.loss))
    except NetnsError as exc:
        print(f"fleet-sim hosts: cannot make the hosts: {exc}", file=sys.stderr)
        return 2
    return _judged(summary, args.out)


def _judged(summary: dict[str, Any], out: str) -> int:
    """Print a live flight's verdict and faults; exit 0 when nothing collided and all arrived."""
    brief = {k: summary[k] for k in ("scenario", "collisions", "min_obstacle_clearance_m",
                                     "min_separation_m", "all_arrived")}
    print(json.dumps({**brief, "latency_ms": summary["live"].get("latency_ms")}))
    for fault in summary["faults"]:
        print(f"fault: {fault}", file=sys.stderr)
    _print_wrote(out, "summary.json, live.json, trajectory.csv, figures and logs/",
                 "summary.json, live.json, trajectory.csv and logs/")
    return 0 if summary["collisions"] == 0 and summary["all_arrived"] else 1


def _report(args: argparse.Namespace) -> int:
    """Exit 0: a whole recording, no collision, all arrived; 1: otherwise (a truncated one is
    never a pass: its end is unknown); 2: no recording to judge."""
    from .report import COMMANDS_FILE, TRUNCATED, ReportError, command_line, report

    try:
        summary = report(Path(args.recording), Path(args.out), args.name, args.d_safe_m,
                         args.arrival_radius_m, args.duration_s)
    except (ReportError, OSError) as exc:
        print(f"fleet-sim report: {args.recording}: {exc}", file=sys.stderr)
        return 2
    brief = {k: summary[k] for k in ("scenario", "collisions", "min_obstacle_clearance_m",
                                     "min_separation_m", "all_arrived")}
    print(json.dumps(brief))
    commands = json.loads((Path(args.out) / COMMANDS_FILE).read_text())
    for command in commands:
        print(f"command at {command_line(command)}")
    for fault in summary["faults"]:
        print(f"fleet-sim report: {args.recording}: {fault}", file=sys.stderr)
    _print_wrote(args.out, f"summary.json, {COMMANDS_FILE}, trajectory.csv and figures",
                 f"summary.json, {COMMANDS_FILE} and trajectory.csv")
    truncated = any(f.startswith(TRUNCATED) for f in summary["faults"])
    return 0 if summary["collisions"] == 0 and summary["all_arrived"] and not truncated else 1


def _scenarios(args: argparse.Namespace) -> int:
    for name in bundled_names("scenarios"):
        s = load_scenario(name)
        about = " ".join(s.scenario.description.split()) if s.scenario.description else ""
        print(f"{name:<24} {len(s.vehicles):>3} vehicles {s.scenario.duration_s:>6.0f} s  {about}")
    print("fleet files: " + ", ".join(bundled_names("fleet")))
    print("use a name wherever a scenario (or, for companion, a fleet file) is asked for")
    return 0


def _live_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every live flight takes (``run``, ``hosts``)."""
    parser.add_argument("scenario", help="scenario TOML file, or a bundled scenario's name (fleet-sim scenarios)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--no-avoidance", action="store_true",
                        help="companions fly straight at the targets")
    parser.add_argument("--obstacle-rate-hz", type=bounded_float(0.0, 1000.0, above=True),
                        default=20.0, help="obstacle track publish rate (default 20)")
    parser.add_argument("--obstacle-delay-s", type=bounded_float(0.0, 10.0), default=None,
                        help="added obstacle track delay (default: the scenario's comm_delay_s)")
    parser.add_argument("--show", action="store_true", help="print the fleet once a second")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fleet-sim",
        description="Simulation side: offline simulator, live emulated flights, PX4-style vehicles, recordings.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    listing = sub.add_parser("scenarios", help="list the bundled scenarios and fleet files")
    listing.set_defaults(func=_scenarios)
    offline = sub.add_parser("offline", help="fly a scenario in the offline numerical simulator")
    offline.add_argument("scenario", help="scenario TOML file, or a bundled scenario's name (fleet-sim scenarios)")
    offline.add_argument("--out", required=True, help="output directory")
    offline.add_argument("--no-avoidance", action="store_true",
                         help="fly straight at the targets (shows the scenario really collides)")
    offline.add_argument("--no-figures", action="store_true",
                         help="write summary.json and trajectory.csv only (faster for big fleets)")
    offline.add_argument("--airframe", choices=("point-mass", "sih-fit", "crisp"),
                         default="point-mass",
                         help="point-mass (default): each vehicle flies the decided acceleration "
                         "exactly; sih-fit, crisp: it flies the companion's setpoints through "
                         "the emulator's PX4 dynamics on PX4 SIH's fitted airframe or on a "
                         "crisper one (docs/airframe-response.md)")
    offline.add_argument("--no-response-model", action="store_true",
                         help="with --airframe: fly the scenario's own limits, without the "
                         "selection's model of the airframe's response (accel_tracked, "
                         "tracking_margin_m)")
    offline.set_defaults(func=_offline)
    from .encounters.cli import add_parser as _add_encounters

    _add_encounters(sub)
    run = sub.add_parser("run", help="fly a scenario live: emulator, companions, Zenoh")
    run.add_argument("--obstacles", choices=("scenario", "adsb"), default="scenario",
                     help="scenario (default): mission control publishes the obstacles' tracks; "
                     "adsb: the fleet hears them only as ADS-B traffic, which every emulated "
                     "PX4 forwards from its receiver (docs/adsb.md)")
    run.add_argument("--adsb-rate-hz", type=bounded_float(0.1, 10.0), default=1.0, metavar="HZ",
                     help="with --obstacles adsb: broadcasts per second of each aircraft (1)")
    run.add_argument("--adsb-noise-m", type=bounded_float(0.0, 1000.0), default=0.0,
                     metavar="STD_M", help="with --obstacles adsb: position noise of each "
                     "broadcast, std per axis (0)")
    run.add_argument("--adsb-drop", type=bounded_float(0.0, 0.99), default=0.0, metavar="P",
                     help="with --obstacles adsb: probability that a receiver misses a "
                     "broadcast (0)")
    _live_arguments(run)
    run.add_argument("--insecure", action="store_true",
                     help="plain TCP bus without credentials or access control (warned); "
                          "default: a per-flight authority and mutual TLS under OUT/pki/")
    run.add_argument("--connect", type=_endpoint, metavar="ENDPOINT",
                     help="join the Zenoh router running there (e.g. `fleet-sim router --listen "
                     "tls/127.0.0.1:7447 --airspace --credentials DIR`), so several fleets share "
                     "one airspace and avoid each other; default: a router of this flight's own "
                     "on a free port")
    run.add_argument("--pki", type=Path, metavar="DIR",
                     help="with --connect: the airspace's authority (a `companion pki init` "
                          "folder with ca.pem and ca.key); this flight's credentials are issued "
                          "from it into OUT/pki/ (README \"Security\")")
    run.add_argument("--admit", action="append", metavar="FLEET",
                     help="another fleet of the airspace this flight hears and avoids "
                          "(repeatable; written to OUT/fleet.toml as [fleet] admit); every "
                          "other fleet's traffic is refused and counted in live.json")
    run.add_argument("--vehicles-per-process", type=_vehicles_per_process, metavar="K",
                     default=1,
                     help="vehicles each companion process flies (`companion run --vehicles`; "
                     "each its own daemon and MAVLink link); default 1, one process each as on "
                     f"airframes; {PACKED_VEHICLES_PER_PROCESS} flies most vehicles on 2 cores "
                     "(README \"How many vehicles fit\")")
    run.add_argument("--px4-sitl", type=Path, metavar="DIR",
                     help="fly real PX4 SITL (PX4's px4 with its SIH quadcopter) instead of the "
                     "emulator: one instance per vehicle, vehicle i as instance i on PX4's ports "
                     "14580+i / 14540+i, spawned below its start; DIR holds run-sih.sh and "
                     "bin/px4 (e.g. ../shared/px4-sitl, see its README)")
    run.add_argument("--px4-param", type=_px4_param, action="append", metavar="NAME=VALUE",
                     help="a PX4 parameter for every vehicle (emulated or real PX4), e.g. "
                     "SDLOG_MODE=-1; repeatable; wins over the scenario's speed limits")
    run.add_argument("--hold-s", type=bounded_float(0.0, 3600.0), default=0.0, metavar="S",
                     help="after the scenario's duration, command the fleet to hold (offboard, "
                          "still avoiding) and keep it in the air S seconds more, so that "
                          "`companion mission ... --config OUT/fleet.toml` can be tried live; "
                          "no vehicle lands on arrival meanwhile (default 0: none)")
    run.set_defaults(func=_run)
    hosts = sub.add_parser("hosts", help="fly a scenario live with every vehicle on a host of "
                           "its own (network namespaces, a router per host; root)")
    _live_arguments(hosts)
    hosts.add_argument("--delay-ms", type=bounded_float(0.0, 10_000.0), default=0.0,
                       help="one-way delay on every router link between hosts, ms (default 0)")
    hosts.add_argument("--loss", type=bounded_float(0.0, 0.5), default=0.0,
                       help="fraction of the packets between hosts dropped, each way (default 0)")
    hosts.set_defaults(func=_hosts)
    proxy = sub.add_parser("delay-proxy", help="a TCP forwarder with a fixed delay each way "
                           "(link delay between hosts, where tc netem is missing)")
    delay_proxy_cli.add_arguments(proxy)
    proxy.set_defaults(func=delay_proxy_cli.main_from_args)
    router = sub.add_parser("router", help="a standalone Zenoh router for a fleet's bus")
    router_cli.add_arguments(router)
    router.set_defaults(func=router_cli.main_from_args)
    mission = sub.add_parser("mission", help="mission control of one flight: obstacles, the go, "
                             "the recording, the summary")
    mission_cli.add_arguments(mission)
    mission.set_defaults(func=mission_cli.main_from_args)
    rep = sub.add_parser("report", help="summary.json and figures of a flight recording (MCAP)")
    rep.add_argument("recording", help="MCAP file from companion monitor --record or fleet-sim run")
    rep.add_argument("--out", required=True, help="output directory")
    rep.add_argument("--name", help="scenario name in the summary (default: the recording's)")
    rep.add_argument("--d-safe-m", type=bounded_float(0.0, 100.0, above=True),
                     help="vehicle separation limit (default: the recording's, else the "
                     "[limits] default)")
    rep.add_argument("--arrival-radius-m", type=bounded_float(0.0, 1000.0, above=True),
                     help="default: the recording's, else 2")
    rep.add_argument("--duration-s", type=bounded_float(0.0, 3600.0, above=True),
                     help="scenario time to judge (default: the recording's, else to the last state)")
    rep.set_defaults(func=_report)
    replay = sub.add_parser("replay", help="republish a flight recording on the bus")
    replay_cli.add_arguments(replay)
    replay.set_defaults(func=replay_cli.main_from_args)
    vehicles = sub.add_parser("vehicles", help="run N PX4-SITL-style emulated vehicles (MAVLink)")
    emulator_cli.build_arg_parser(vehicles)
    vehicles.set_defaults(func=emulator_cli.main_from_args)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ScenarioError, ConfigError) as exc:
        print(f"fleet-sim: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
