"""`fleet-sim vehicles` / `python -m sim.emulator`: run N emulated PX4 vehicles.

The `fleet-sim` entry point (sim/cli.py) owns the top-level parser; it calls
build_arg_parser() on its `vehicles` sub-parser and main_from_args() to run.
Faults are injected on a schedule (`--fault T_S@VEHICLE:KIND[=ARGS]`) or, with
`--control-stdin`, one `VEHICLE:KIND[=ARGS]` per line on standard input.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import signal
import sys
import time

from companion.scenario import ScenarioError

from .disturbances import NoiseConfig, WindConfig
from .faults import Faults
from .faultspec import FaultSpec, parse_fault, parse_timed_fault
from .fleet import Fleet, PortBases
from .geo import PX4_SITL_HOME, GeoPoint
from .params import Params
from .scenario import load_setup
from .traffic import Traffic, TrafficConfig

__all__ = ["build_arg_parser", "main", "main_from_args"]

log = logging.getLogger("sim.emulator.cli")


def _numbers(text: str, count: int, what: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected {what} ({count} finite numbers)")
    return values


def _home(text: str) -> GeoPoint:
    lat, lon, alt = _numbers(text, 3, "LAT,LON,ALT")
    return GeoPoint(lat, lon, alt)


def _non_negative(text: str) -> float:
    (value,) = _numbers(text, 1, "a number >= 0")
    if value < 0:
        raise argparse.ArgumentTypeError("expected a number >= 0")
    return value


def _positive(text: str) -> float:
    value = _non_negative(text)
    if value <= 0:
        raise argparse.ArgumentTypeError("expected a number > 0")
    return value


def _timed_fault(text: str) -> FaultSpec:
    try:
        return parse_timed_fault(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_arg_parser(parser: argparse.ArgumentParser) -> None:
    """Add the emulator's options to parser."""
    d = PortBases()
    h = PX4_SITL_HOME
    parser.add_argument("--count", type=int, default=None,
                        help="number of vehicles (default: the scenario's, else 1); without a scenario "
                             "vehicle i stands 3*i m north of the first, as in PX4's multi-vehicle SITL")
    parser.add_argument("--vehicle", type=int, action="append", default=None, metavar="I",
                        help="run only vehicle I of the N (its sysid, ports, start and seed as "
                             "in the whole fleet; repeatable): one PX4 per host")
    parser.add_argument("--scenario", help="scenario TOML file: vehicle i stands below its start; its seed and "
                        "[environment] (wind, gusts, noise) apply unless overridden below, and PX4's speed "
                        "limits (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN) are raised to its v_max "
                        "within their ranges unless --param sets them")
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
    parser.add_argument("--wind", type=lambda t: _numbers(t, 3, "N,E,D in m/s"), default=None, metavar="N,E,D",
                        help="mean wind, where the air moves to, local NED m/s (default: calm)")
    parser.add_argument("--gusts", type=_non_negative, default=None, metavar="STD_M_S",
                        help="gust strength, standard deviation per axis in m/s (default 0)")
    parser.add_argument("--gust-time-constant", type=_positive, default=None, metavar="S",
                        help="gust correlation time in s (default 2)")
    parser.add_argument("--noise", type=lambda t: _numbers(t, 2, "POS_STD_M,VEL_STD_M_S"), default=None,
                        metavar="POS_STD_M,VEL_STD_M_S", help="sensor noise on reported position and velocity")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed for gusts and noise (default: the scenario's seed, else 0); vehicle i uses seed+i")
    parser.add_argument("--fault", type=_timed_fault, action="append", default=[], metavar="T_S@VEHICLE:KIND[=ARGS]",
                        help="inject a fault T_S after start (repeatable): link_loss=S, gps_loss[=on|off], "
                             "battery=PCT, low_battery[=low|critical|emergency], wind=N,E,D[,GUST[,TAU]], "
                             "param=NAME,VALUE, reboot, clock_rate=RATE, clock_skew=SKEW_S; "
                             "VEHICLE is a number or 'all'")
    parser.add_argument("--control-stdin", action="store_true",
                        help="read VEHICLE:KIND[=ARGS] fault lines from standard input while running")
    parser.add_argument("--obstacles", choices=("none", "adsb"), default="none",
                        help="adsb: every vehicle's receiver hears the --scenario's obstacles as "
                             "ADS-B aircraft, forwarded as ADSB_VEHICLE like PX4 (docs/adsb.md)")
    parser.add_argument("--adsb-rate-hz", type=_positive, default=1.0, metavar="HZ",
                        help="broadcasts per second of each aircraft (default 1; 0.1-10)")
    parser.add_argument("--adsb-noise-m", type=_non_negative, default=0.0, metavar="STD_M",
                        help="position noise of each broadcast, std per axis (default 0)")
    parser.add_argument("--adsb-drop", type=_non_negative, default=0.0, metavar="P",
                        help="probability that a receiver misses a broadcast (default 0)")
    parser.add_argument("--adsb-emitter-type", type=int, default=14, metavar="N",
                        help="ADSB_EMITTER_TYPE of the aircraft (default 14, UAV; 1 light aircraft)")
    parser.add_argument("--adsb-t0", type=float, default=None, metavar="WALL_S",
                        help="wall-clock time of scenario t = 0 (default: the emulator's start); "
                             "with --control-stdin a line 'traffic:t0=WALL_S' sets it later")
    parser.add_argument("--adsb-wait-go", action="store_true",
                        help="the aircraft sit at their starts until --adsb-t0 or a "
                             "'traffic:t0=WALL_S' line (needs --control-stdin)")
    parser.add_argument("--log-level", default="INFO", type=str.upper,
                        choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"),
                        help="logging level (default INFO)")


def _params(pairs: list[str]) -> dict[str, float]:
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--param {pair!r}: expected NAME=VALUE with a number") from None
        if not sep:
            raise ValueError(f"--param {pair!r}: expected NAME=VALUE")
    return out


class _DryRun:
    """A FaultTarget that only has default parameters: checks a fault's arguments up front."""

    params = Params()

    def __getattr__(self, name: str) -> object:
        return lambda *args: None


def _check_fault(spec: FaultSpec, instances: list[int], source: str) -> None:
    if spec.vehicle is not None and spec.vehicle not in instances:
        raise ValueError(f"{source}: vehicle {spec.vehicle} is not run here ({_listing(instances)})")
    try:
        spec.apply(Faults(_DryRun()))  # type: ignore[arg-type]
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def _listing(instances: list[int]) -> str:
    return (f"0..{instances[-1]}" if instances == list(range(len(instances)))
            else ", ".join(map(str, instances)))


def _instances(fleet: Fleet) -> list[int]:
    return [v.config.instance for v in fleet.vehicles]


def _inject(fleet: Fleet, spec: FaultSpec) -> None:
    targets = fleet.vehicles if spec.vehicle is None else [fleet.vehicle(spec.vehicle)]
    for v in targets:
        spec.apply(v.faults)
    log.info("fault %s on %s", spec.kind, "all vehicles" if spec.vehicle is None else f"vehicle {spec.vehicle}")


async def _scheduled(fleet: Fleet, faults: list[FaultSpec]) -> None:
    for spec in sorted(faults, key=lambda s: s.at_s):
        await asyncio.sleep(max(0.0, spec.at_s - fleet.clock()))
        _inject(fleet, spec)


def _stdin_line(fleet: Fleet) -> None:
    """One control line; a bad one is reported and ignored, never fatal."""
    line = sys.stdin.readline()
    if not line:
        asyncio.get_running_loop().remove_reader(sys.stdin.fileno())
        return
    if not line.strip():
        return
    if line.startswith("traffic:"):
        _traffic_line(fleet, line)
        return
    try:
        spec = parse_fault(line)
        _check_fault(spec, _instances(fleet), "stdin")
    except ValueError as exc:
        print(f"fleet-sim vehicles: ignored {line.strip()!r}: {exc}", file=sys.stderr, flush=True)
        return
    _inject(fleet, spec)
    print(f"ok {line.strip()}", flush=True)


def _traffic_line(fleet: Fleet, line: str) -> None:
    """``traffic:t0=WALL_S``: the simulated ADS-B traffic's scenario clock starts then."""
    key, _, value = line.strip().partition(":")[2].partition("=")
    try:
        if fleet.traffic is None or key != "t0":
            raise ValueError("expected traffic:t0=WALL_S, with --obstacles adsb")
        fleet.traffic.go(float(value))
    except ValueError as exc:
        print(f"fleet-sim vehicles: ignored {line.strip()!r}: {exc}", file=sys.stderr, flush=True)
        return
    print(f"ok {line.strip()}", flush=True)


def _traffic(args: argparse.Namespace, seed: int) -> Traffic | None:
    """The --obstacles adsb traffic of the --scenario (ValueError naming what is wrong)."""
    if args.obstacles != "adsb":
        return None
    if not args.scenario:
        raise ValueError("--obstacles adsb needs --scenario (its obstacles are the aircraft)")
    if args.adsb_wait_go and not args.control_stdin and args.adsb_t0 is None:
        raise ValueError("--adsb-wait-go needs --control-stdin (or --adsb-t0): nothing else "
                         "can start the traffic's clock")
    from companion.scenario import load_scenario

    traffic = Traffic(load_scenario(args.scenario), args.home, TrafficConfig(
        args.adsb_rate_hz, args.adsb_noise_m, args.adsb_drop, args.adsb_emitter_type, seed))
    if args.adsb_t0 is not None or not args.adsb_wait_go:
        traffic.go(args.adsb_t0 if args.adsb_t0 is not None else time.time())
    return traffic


async def _serve(fleet: Fleet, faults: list[FaultSpec], control_stdin: bool) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with fleet:
        for line in fleet.describe():
            print(line, flush=True)
        schedule = loop.create_task(_scheduled(fleet, faults))
        if control_stdin:
            loop.add_reader(sys.stdin.fileno(), _stdin_line, fleet)
        await stop.wait()
        schedule.cancel()


def main_from_args(args: argparse.Namespace) -> int:
    """Run until Ctrl-C or SIGTERM; 0 on a clean stop, 2 on bad arguments or busy ports."""
    logging.basicConfig(level=getattr(logging, args.log_level),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        setup = load_setup(args.scenario) if args.scenario else None
        starts = setup.starts_ned_m if setup else None
        count = args.count or len(starts or []) or 1
        if count < 1:
            raise ValueError("--count must be at least 1")
        wind = setup.wind if setup else None
        if args.wind is not None or args.gusts is not None or args.gust_time_constant is not None:
            base = wind or WindConfig()
            wind = WindConfig(mean_ned_mps=tuple(args.wind) if args.wind is not None else base.mean_ned_mps,  # type: ignore[arg-type]
                              gust_std_mps=args.gusts if args.gusts is not None else base.gust_std_mps,
                              gust_time_constant_s=(args.gust_time_constant if args.gust_time_constant is not None
                                                    else base.gust_time_constant_s))
        noise = NoiseConfig(*args.noise) if args.noise is not None else (setup.noise if setup else None)
        seed = args.seed if args.seed is not None else (setup.seed if setup else 0)
        ports = PortBases(args.api_bind_base, args.api_remote_base, None if args.no_gcs else args.gcs_bind_base,
                          args.gcs_remote_port)
        params = {**(setup.params if setup else {}), **_params(args.param)}  # --param wins
        fleet = Fleet(count, ports, starts, home=args.home, params=params, wind=wind, noise=noise,
                      seed=seed, only=args.vehicle, traffic=_traffic(args, seed))
        for spec in args.fault:
            _check_fault(spec, _instances(fleet), "--fault")
    except KeyError as exc:  # str() of a KeyError quotes its message once more
        print(f"fleet-sim vehicles: {exc.args[0]}", file=sys.stderr)
        return 2
    except (OSError, ValueError, ScenarioError) as exc:
        print(f"fleet-sim vehicles: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(_serve(fleet, args.fault, args.control_stdin))
    except OSError as exc:
        print(f"fleet-sim vehicles: cannot bind: {exc}", file=sys.stderr)
        return 2
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.emulator", description=__doc__)
    build_arg_parser(parser)
    return main_from_args(parser.parse_args(argv))
