"""``companion mission ACTION --config FLEET.toml [--formation NAME]``: command a live flight.

ACTION is ``go``, ``hold``, ``resume``, ``land``, ``abort``, ``goto N E D``, ``route FILE``,
``shape FILE``, ``return`` or ``fence FILE`` (docs/operations.md, docs/geofence.md); ``goto``
moves the formation's reference point (its route's last waypoint; without a route the centroid
of its members' fleet-file targets) to N E D, every member's target by the same offset;
``route`` flies the waypoints of FILE (the project's TOML, or a QGroundControl .plan) in the
shape in force; ``shape`` re-forms into FILE's slots (``slots = [[n, e, d], ...]``, each member
to the slot that makes the total travel least); ``return`` flies back to the start slots, then
lands or holds (``on_return``); ``fence`` gives the addressed formations FILE's ``[fence]``
(the fleet file's keys).
It joins the bus as the fleet file's ``[operator]`` (the ``mission`` role: only it may put
``fleet/<f>/command``), waits until it hears the addressed vehicles (so the command reaches
them: peers link directly), sends one :class:`~companion.schema.MissionCommand` and prints every
addressed vehicle's answer. Exit 0: every addressed vehicle accepted; 1: one refused or did not
answer within ``--timeout-s`` (default 1 s); 2: bad arguments or config (nothing sent).
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from .commands import ACTIONS, ANSWER_TIMEOUT_S, Answer, Commander, addressed, unknown_formations
from .config import ConfigError, ZenohSettings, formation_route, load_config, load_operator_zenoh, read_fleet_file
from .keys import Keys
from .schema import Action, MissionCommand, Vec3, WaypointRow

__all__ = ["FleetTarget", "add_arguments", "fleet_target", "main_from_args", "open_commander",
           "send_command"]

#: How long to wait to hear the addressed vehicles before sending anyway.
HEAR_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class FleetTarget:
    """What a command needs from the fleet file: the fleet, its formations, the operator's bus."""

    fleet: str
    fleet_formations: dict[int, str]
    #: Each vehicle's fleet-file target.
    targets: dict[int, tuple[float, float, float]]
    admit: list[str]
    zenoh: ZenohSettings
    #: Each formation's reference point at the end of its fleet-file route (what ``goto``
    #: moves; without one: the centroid of the targets) and its members' slots.
    references: dict[str, Vec3] = field(default_factory=dict)
    slots: dict[str, dict[int, Vec3]] = field(default_factory=dict)
    #: The fleet frame's geodetic origin (a .plan's waypoints are mapped into the frame by it).
    origin: Vec3 = (0.0, 0.0, 0.0)


def fleet_target(path: str | Path, credentials: Path | None = None,
                 connect: list[str] | None = None) -> FleetTarget:
    """The fleet file's fleet and ``[operator]`` bus; ``credentials``: a `companion pki`
    folder whose ``mission`` credentials replace the file's; ``connect``: other endpoints."""
    fleet = read_fleet_file(path)
    entries = fleet.vehicles
    config = load_config(path, min(v.id for v in entries))
    references, slots, targets = {}, {}, {}
    for name in sorted({v.formation or "" for v in entries}):
        route = formation_route(fleet, name, str(path))
        references[name] = route.reference(len(route.waypoints) - 1)
        slots[name] = dict(route.slots)
        targets.update({v: route.final_target(v) for v in route.members})
    settings = load_operator_zenoh(path)
    if credentials is not None:
        from . import pki

        c = pki.credentials(credentials, "mission")
        settings = msgspec.structs.replace(settings, tls_ca=str(c.ca_pem), insecure=False,
                                           tls_certificate=str(c.certificate_pem),
                                           tls_private_key=str(c.private_key_pem))
    if connect:
        settings = msgspec.structs.replace(settings, connect=list(connect))
    return FleetTarget(config.fleet.name, dict(config.fleet_formations), targets,
                       list(config.fleet.admit), settings, references, slots,
                       tuple(config.fleet.origin))  # type: ignore[arg-type]


def goto_offset(target: FleetTarget, formations: list[str], point_ned_m: list[float]
                ) -> tuple[float, float, float]:
    """The offset that puts the formation's reference point at ``point``: its fleet-file
    route's last waypoint, or (no route) the centroid of its members' targets; every member's
    target moves by it (the vehicles add it to the same point). Needs one formation: by
    ``formations`` or, if the fleet has one, that one (ConfigError)."""
    names = sorted(set(target.fleet_formations.values()))
    if len(point_ned_m) != 3 or not all(map(math.isfinite, point_ned_m)):
        raise ConfigError(f"goto needs a point N E D (three finite numbers, metres in the fleet "
                          f"frame), got {point_ned_m}")
    if len(formations) > 1 or (not formations and len(names) > 1):
        raise ConfigError(f"goto moves one formation: give --formation NAME (the fleet's: "
                          f"{', '.join(map(repr, names))})")
    formation = one_formation(target, formations, "goto")
    members = addressed([formation], target.fleet_formations)
    centroid = target.references.get(formation) or [
        sum(target.targets[m][k] for m in members) / len(members) for k in range(3)]
    return (point_ned_m[0] - centroid[0], point_ned_m[1] - centroid[1],
            point_ned_m[2] - centroid[2])


def one_formation(target: FleetTarget, formations: list[str], action: str) -> str:
    """The one formation ``action`` addresses: by ``formations`` or, if the fleet has one,
    that one (ConfigError otherwise)."""
    names = sorted(set(target.fleet_formations.values()))
    if len(formations) > 1 or (not formations and len(names) > 1):
        raise ConfigError(f"{action} addresses one formation: give --formation NAME (the "
                          f"fleet's: {', '.join(map(repr, names))})")
    formation = formations[0] if formations else names[0]
    if not addressed([formation], target.fleet_formations):
        raise ConfigError(f"--formation {formation!r}: not a formation of fleet {target.fleet!r} "
                          f"(its formations: {', '.join(map(repr, names))})")
    return formation


def route_rows(target: FleetTarget, path: str) -> list[WaypointRow]:
    """The waypoints of a route file as a ``route`` command carries them (ConfigError)."""
    from .routes import RouteError, load_route_file, waypoint_row

    try:
        return [waypoint_row(w) for w in load_route_file(path, target.origin)]
    except RouteError as exc:
        raise ConfigError(str(exc)) from exc


def shape_slots(target: FleetTarget, formation: str, path: str) -> list[Vec3]:
    """The slots of a shape file, refused here (nothing sent) when there are fewer than the
    formation's members (ConfigError)."""
    from .routes import RouteError, load_shape_file

    try:
        slots = load_shape_file(path)
    except RouteError as exc:
        raise ConfigError(str(exc)) from exc
    members = addressed([formation], target.fleet_formations)
    if len(slots) < len(members):
        raise ConfigError(f"{path}: {len(slots)} slots for the {len(members)} members "
                          f"{members} of formation {formation!r}: a shape needs a slot for "
                          f"every member")
    return slots


def open_commander(target: FleetTarget) -> Commander:
    import zenoh

    from .bus import zenoh_config

    session = zenoh.open(zenoh_config(target.zenoh, None, target.fleet,
                                      sorted(target.fleet_formations), target.admit))
    return Commander(session, Keys(target.fleet), target.fleet_formations)


def wait_to_hear(commander: Commander, vehicles: list[int], timeout_s: float) -> set[int]:
    """Block until a state of each of ``vehicles`` arrived (at most ``timeout_s``): the sign
    that the links to them are up, so a command put now reaches them. The ones heard."""
    heard: set[int] = set()
    done = threading.Event()
    keys = commander.keys

    def on_state(sample: object) -> None:
        key = str(sample.key_expr)  # type: ignore[attr-defined]
        where = keys.parse(key)
        if where is not None and where[0] == "state" and where[1].isdigit():
            heard.add(int(where[1]))
            if heard.issuperset(vehicles):
                done.set()

    subscriber = commander.session.declare_subscriber(keys.all_states, on_state)
    try:
        done.wait(timeout_s)
    finally:
        subscriber.undeclare()
    return heard & set(vehicles)


def send_command(commander: Commander, action: Action, formations: list[str],
                 lead_s: float = 0.5, timeout_s: float = ANSWER_TIMEOUT_S,
                 hear_timeout_s: float = HEAR_TIMEOUT_S, t_effective_s: float | None = None,
                 offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 waypoints: list[WaypointRow] | None = None, slots: list[Vec3] | None = None,
                 fence: tuple[float, ...] = ()) -> tuple[MissionCommand, list[Answer]]:
    """The CLI's path: refuse an unknown formation (ConfigError, nothing sent), wait to hear
    the addressed vehicles, send, and collect every addressed vehicle's answer."""
    unknown = unknown_formations(formations, commander.fleet_formations)
    if unknown:
        names = sorted(set(commander.fleet_formations.values()))
        raise ConfigError(f"--formation {', '.join(map(repr, unknown))}: not a formation of fleet "
                          f"{commander.keys.fleet!r} (its formations: "
                          f"{', '.join(repr(n) for n in names)}; '' is the unnamed one)")
    wait_to_hear(commander, addressed(formations, commander.fleet_formations), hear_timeout_s)
    return commander.command(action, formations, lead_s, timeout_s, t_effective_s, offset_ned_m,
                             waypoints or (), slots or (), fence)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .argtypes import bounded_float

    parser.add_argument("action", choices=ACTIONS,
                        help="go: start the mission; hold: hold position in offboard, still "
                             "avoiding; resume: fly the targets again; land: PX4 Land; "
                             "abort: PX4 Hold at once (offboard stopped, no avoidance); goto N E D: "
                             "move the formation's reference point there; route FILE: fly "
                             "FILE's waypoints (TOML or QGroundControl .plan); shape FILE: "
                             "re-form into FILE's slots; return: back to the start slots, "
                             "then land or hold (on_return); fence FILE: fly FILE's [fence] "
                             "(an empty table: none), checked by every member")
    parser.add_argument("point", nargs="*", metavar="N E D | FILE",
                        help="goto: the reference point, metres (fleet frame, NED); route, "
                             "shape, fence: the file")
    parser.add_argument("--config", required=True, metavar="FLEET_FILE",
                        help="fleet file: fleet, formations, [zenoh] and [operator] (the "
                             "mission role's credentials), e.g. OUT/fleet.toml of fleet-sim run")
    parser.add_argument("--formation", action="append", default=[], metavar="NAME",
                        help="address this formation only (repeatable; default: every "
                             "formation of the fleet; '' is the unnamed one)")
    parser.add_argument("--credentials", type=Path, metavar="DIR",
                        help="a `companion pki` folder: use its mission.pem/.key and ca.pem "
                             "instead of the fleet file's [operator] credentials")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="endpoint to connect to instead of the fleet file's (repeatable)")
    parser.add_argument("--lead-s", type=bounded_float(0.05, 60.0), default=0.5,
                        help="the command acts this long after it is sent, on the same tick "
                             "for every member (default 0.5)")
    parser.add_argument("--timeout-s", type=bounded_float(0.0, 60.0, above=True),
                        default=ANSWER_TIMEOUT_S,
                        help=f"wait this long for the answers (default {ANSWER_TIMEOUT_S:g})")


def main_from_args(args: argparse.Namespace) -> int:
    target = fleet_target(args.config, args.credentials, args.connect)
    offset = (0.0, 0.0, 0.0)
    waypoints: list[WaypointRow] = []
    slots: list[Vec3] = []
    fence: tuple[float, ...] = ()
    if args.action == "goto":
        try:
            point = [float(x) for x in args.point]
        except ValueError as exc:
            raise ConfigError(f"goto needs a point N E D (three numbers), got {args.point}") \
                from exc
        offset = goto_offset(target, args.formation, point)
    elif args.action in ("route", "shape"):
        if len(args.point) != 1:
            raise ConfigError(f"{args.action} takes one FILE, got {args.point or 'none'}")
        formation = one_formation(target, args.formation, args.action)
        if args.action == "route":
            waypoints = route_rows(target, args.point[0])
        else:
            slots = shape_slots(target, formation, args.point[0])
    elif args.action == "fence":
        if len(args.point) != 1:
            raise ConfigError(f"fence takes one FILE, got {args.point or 'none'}")
        from .geofence import FenceRefused, fence_to_flat, load_fence_file

        try:
            fence = fence_to_flat(load_fence_file(args.point[0]))
        except FenceRefused as exc:
            raise ConfigError(str(exc)) from exc
    elif args.point:
        raise ConfigError(f"{args.action} takes no point or file (goto N E D, route FILE, "
                          f"shape FILE and fence FILE do)")
    unknown = unknown_formations(args.formation, target.fleet_formations)
    if unknown:  # before joining the bus: nothing is sent
        names = sorted(set(target.fleet_formations.values()))
        raise ConfigError(f"--formation {', '.join(map(repr, unknown))}: not a formation of "
                          f"{args.config} (its formations: {', '.join(repr(n) for n in names)}; "
                          "'' is the unnamed one)")
    try:
        commander = open_commander(target)
    except Exception as exc:  # zenoh.ZError and OSError: tell the user, exit 2
        raise ConfigError(f"cannot join the fleet's bus ({target.zenoh.connect or '-'}): "
                          f"{exc}") from exc
    try:
        command, answers = send_command(commander, args.action, args.formation, args.lead_s,
                                        args.timeout_s, offset_ned_m=offset,
                                        waypoints=waypoints, slots=slots, fence=fence)
    finally:
        commander.close()
        commander.session.close()
    scope = ", ".join(repr(f) for f in args.formation) or "every formation"
    print(f"{command.action} (seq {command.seq}, {scope}, effective "
          f"{time.strftime('%H:%M:%S', time.localtime(command.t_effective_s))}"
          f".{int(command.t_effective_s % 1 * 1000):03d}):")
    for answer in answers:
        print(f"  {answer.line()}")
    missing = [a.vehicle for a in answers if a.ack is None]
    refused = [a.vehicle for a in answers if a.ack is not None and not a.ack.accepted]
    if missing:
        print(f"no answer within {args.timeout_s:g} s from {missing}: not reached, or the "
              "credentials are not the mission role's (the access control drops its commands)")
    if refused:
        print(f"refused by {refused}")
    return 0 if not missing and not refused else 1
