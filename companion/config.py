"""Companion configuration: one fleet file (TOML) lists the formation and every setting; each
``[[vehicles]]`` entry may override any table for that vehicle alone.

Why one file: every member must agree on the member order (sorted vehicle ids) and on the
fleet's key expressions, so they come from the same place. Parsing is strict (msgspec, unknown
keys rejected) and every value is checked before anything flies; errors name the file and the
key path, e.g. ``fleet.toml (vehicle 2): Expected `float`, got `str` - at `$.mission.takeoff_alt_m```.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import msgspec

from .adsb import AdsbSettings
from .catalog import not_found, resolve
from .gcsreport import GcsSettings
from .geofence import FenceSpec
from .scenario import KeyChunk, Limits, RouteSpec, Triple, WaypointSpec, altitude_problems, bound_hint, bounded
from .structs import Strict as _Strict  # the one strict base of every schema
from .vehicleclock import ClockSettings

#: A replay's fleet names start with this; the access control lets the ``replay`` role publish
#: only under them (:mod:`companion.security`), so no live fleet may fly as or admit one.
REPLAY_PREFIX = "replay-"

#: PX4 SITL's API link of instance i sends to this port + i.
MAVLINK_BASE_PORT = 14540


class ConfigError(ValueError):
    """A config that cannot be flown; the message names the file, the vehicle and the key."""


class FleetInfo(_Strict):
    #: The fleet's key prefix (``fleet/<name>/...``), so a valid Zenoh key chunk.
    name: KeyChunk
    #: Geodetic origin of the shared local NED frame: latitude, longitude (deg), altitude AMSL (m).
    #: Each PX4 reports positions in its own local frame (anchored where it booted); the daemon
    #: maps them into this one frame through the vehicle's home position. Default: PX4 SITL home.
    origin: Triple = (47.397742, 8.545594, 488.0)
    #: The other fleets whose vehicles and obstacle tracks this fleet hears and avoids (an
    #: airspace shared by several fleets); every other fleet's traffic is not subscribed to
    #: (and, with ``[zenoh] airspace``, not let in by the access control). README "Security".
    admit: list[KeyChunk] = []


#: A Zenoh locator, ``PROTOCOL/ADDRESS`` (``tcp/127.0.0.1:7447``, ``udp/[::1]:7447``).
ENDPOINT_PATTERN = r"^[a-z][a-z0-9-]*/\S+$"
Endpoint = Annotated[str, msgspec.Meta(pattern=ENDPOINT_PATTERN)]


class ZenohSettings(_Strict):
    mode: Literal["peer", "client"] = "peer"
    #: Endpoints to connect to, e.g. ``["tcp/127.0.0.1:7447"]`` (a router or other peers).
    connect: list[Endpoint] = []
    #: Endpoints to listen on (peer mode), e.g. ``["tcp/127.0.0.1:0"]``.
    listen: list[Endpoint] = []
    #: Multicast scouting is off by default: explicit endpoints open in milliseconds.
    multicast_scouting: bool = False
    #: Mutual TLS (README "Security"): the fleet authority's certificate and this process's
    #: certificate and private key, PEM files (relative paths: to the fleet file's folder).
    tls_ca: str = ""
    tls_certificate: str = ""
    tls_private_key: str = ""
    #: No authentication and no access control (an isolated test bench only; warns at start).
    insecure: bool = False
    #: The bus is an airspace shared with other fleets of the same authority: the access
    #: control admits every fleet's ``vehicle-<id>`` on its id's keys (README "Security").
    airspace: bool = False


class Control(_Strict):
    #: Ticks per second; PX4 wants offboard setpoints at >= 2 Hz, its onboard link gives
    #: position at 30 Hz, so more than 100 Hz only repeats decisions on the same telemetry.
    rate_hz: bounded(2.0, 100.0) = 20.0
    #: Snapshot time lags "now" by this much so every member's state of that time has arrived
    #: (>= the bus latency). Members whose state is older than the snapshot are extrapolated.
    snapshot_lag_s: bounded(0.0, 10.0) = 0.1
    #: A member this silent leaves the formation (it is still avoided until ``forget_s``).
    staleness_s: bounded(0.0, 600.0, above=True) = 1.5
    #: A silent vehicle or obstacle is still avoided (growing radius) until this age.
    forget_s: bounded(0.0, 3600.0, above=True) = 10.0
    #: How long each member's published states are kept for snapshots (must cover
    #: ``staleness_s + snapshot_lag_s``).
    history_s: bounded(0.0, 3600.0, above=True) = 2.0
    #: No own telemetry for longer than this: stop streaming setpoints (PX4 fails over).
    telemetry_timeout_s: bounded(0.0, 60.0, above=True) = 0.5
    #: The setpoints fly a reference: the motion the decisions planned, which PX4 tracks this
    #: far behind (real PX4 SITL: ~0.4 s, 2 m at 5 m/s). Decisions are taken for the reference
    #: against the world this much later, where the vehicle will be when it gets there. None:
    #: measured in flight (the reference's lead over the vehicle, along its velocity).
    tracking_lag_s: bounded(0.0, 2.0) | None = None
    #: A reference farther than this from the vehicle (position, m, from the stretch it flies
    #: in ``tracking_lag_s``; velocity, m/s) is pulled back to this distance.
    reference_reset_m: bounded(0.0, 100.0, above=True) = 3.0
    reference_reset_mps: bounded(0.0, 100.0, above=True) = 2.5


class Mission(_Strict):
    takeoff_alt_m: bounded(0.0, 1000.0, above=True) = 5.0
    on_arrival: Literal["hold", "land"] = "hold"
    #: After a ``return`` command has brought the formation back to its start slots.
    on_return: Literal["hold", "land"] = "land"
    arrival_radius_m: bounded(0.0, 1000.0, above=True) = 2.0
    strategy: Literal["keep", "split", "independent"] = "keep"
    #: False: fly straight at the target with no avoidance (demonstrates a collision).
    avoidance: bool = True
    #: Hover at ``start`` reporting "ready" until the fleet's mission go; False: go at once.
    wait_for_go: bool = True
    #: Give up waiting for the vehicle's health / takeoff after this long.
    setup_timeout_s: bounded(0.0, 3600.0, above=True) = 60.0
    #: Where the formation's route comes from: ``fleet``, the fleet file (and operator
    #: commands); ``px4``, also the mission a ground station uploads to the formation's leader's
    #: PX4, which the leader publishes as a ``route`` command (docs/operations.md). The same
    #: for every member of a formation; ``px4`` needs ``[operator]``'s mission credentials.
    source: Literal["fleet", "px4"] = "fleet"


class Overrides(_Strict):
    """What a ``[[vehicles]]`` entry may set besides its id (each table merges key by key)."""

    #: Vehicle i is MAVLink system id i+1 (1..255).
    id: Annotated[int, msgspec.Meta(ge=0, le=254)]
    #: Required unless the vehicle's formation has a ``[[routes]]`` entry (its last waypoint
    #: plus the vehicle's slot is the target then).
    target: Triple | None = None
    #: Where the vehicle hovers, ready, before the go (fleet frame); default: above its home.
    start: Triple | None = None
    #: The formation this vehicle flies in; vehicles without one form one unnamed formation.
    formation: KeyChunk | None = None
    mavlink_url: str | None = None
    #: This vehicle's own ADS-B Out, if it has one: never an obstacle to the fleet.
    icao_address: Annotated[int, msgspec.Meta(ge=1, le=0xFFFFFF)] | None = None
    callsign: Annotated[str, msgspec.Meta(min_length=1, max_length=8)] | None = None
    zenoh: dict[str, Any] = {}
    control: dict[str, Any] = {}
    mission: dict[str, Any] = {}
    limits: dict[str, Any] = {}
    adsb: dict[str, Any] = {}
    clock: dict[str, Any] = {}
    gcs: dict[str, Any] = {}


class Operator(_Strict):
    """``[operator]``: how ``companion mission`` (the ``mission`` role) joins the bus."""

    #: Keys of ``[zenoh]`` that differ for the operator: its credentials, e.g.
    #: ``{ tls_certificate = "pki/mission.pem", tls_private_key = "pki/mission.key" }``.
    zenoh: dict[str, Any] = {}


class FleetFile(_Strict):
    fleet: FleetInfo
    vehicles: list[Overrides]
    zenoh: dict[str, Any] = {}
    operator: Operator = Operator()
    control: dict[str, Any] = {}
    mission: dict[str, Any] = {}
    limits: dict[str, Any] = {}
    #: Each formation's route and shape (docs/operations.md); a formation without one flies
    #: to its members' targets (a one-leg route).
    routes: list[RouteSpec] = []
    #: ``[adsb]``: ADS-B traffic heard through PX4 (:class:`companion.adsb.AdsbSettings`).
    adsb: dict[str, Any] = {}
    #: ``[clock]``: the host clock against the vehicle's GPS time
    #: (:class:`companion.vehicleclock.ClockSettings`).
    clock: dict[str, Any] = {}
    #: ``[gcs]``: threats told to the ground station (:class:`companion.gcsreport.GcsSettings`).
    gcs: dict[str, Any] = {}
    #: ``[fence]``: where the vehicles may fly (docs/geofence.md), the same for every vehicle.
    fence: FenceSpec = FenceSpec()


class CompanionConfig(_Strict):
    """Everything one daemon needs, after the vehicle's overrides are applied."""

    fleet: FleetInfo
    vehicle_id: Annotated[int, msgspec.Meta(ge=0, le=254)]
    #: The vehicle's formation ("" for the fleet's unnamed one) and its members in member
    #: order (sorted ids); the fleet's other vehicles, and every vehicle of another fleet, are
    #: avoided, not flown with.
    formation: str
    members: list[int]
    #: Every vehicle of the fleet and its formation name: a state of the fleet that names
    #: another is noticed (and the vehicle avoided, not flown with).
    fleet_formations: dict[int, str]
    target: Triple
    start: Triple | None
    mavlink_url: str
    zenoh: ZenohSettings
    control: Control
    mission: Mission
    limits: Limits
    #: The fleet's own ADS-B Out (every ``[[vehicles]]`` entry's) is in ``ignore_icao`` and
    #: ``ignore_callsigns``.
    adsb: AdsbSettings = AdsbSettings()
    clock: ClockSettings = ClockSettings()
    gcs: GcsSettings = GcsSettings()
    #: The formation's route (:mod:`companion.routes`): its waypoints, every member's slot
    #: (id -> offset from the reference point, NED m) and every member's start (for
    #: ``return``). Empty: a one-leg route to ``target`` whose other slots are unknown.
    waypoints: list[WaypointSpec] = []
    slots: dict[int, Triple] = {}
    member_starts: dict[int, Triple] = {}
    #: The fleet's geofence (docs/geofence.md): no stopping path leaves it.
    fence: FenceSpec = FenceSpec()
    #: With ``[mission] source = "px4"``: the bus as the fleet file's ``[operator]`` (the
    #: mission role) joins it, which the formation's leader publishes its PX4's mission with.
    operator_zenoh: ZenohSettings | None = None

    @property
    def index(self) -> int:
        return self.members.index(self.vehicle_id)

    @property
    def period_s(self) -> float:
        return 1.0 / self.control.rate_hz


def default_mavlink_url(vehicle_id: int) -> str:
    return f"udpin://0.0.0.0:{MAVLINK_BASE_PORT + vehicle_id}"


def _hint(exc: Exception) -> str:
    if repr(ENDPOINT_PATTERN)[1:-1] in str(exc):
        return " (endpoints look like tcp/127.0.0.1:7447)"
    return bound_hint(exc)


def read_fleet_file(path: str | Path) -> FleetFile:
    """The fleet file as written (no overrides applied), or a bundled one by name (see
    :mod:`companion.catalog`); ConfigError saying what is wrong."""
    path = resolve(path, "fleet")
    try:
        fleet = msgspec.toml.decode(path.read_bytes(), type=FleetFile)
    except FileNotFoundError as exc:
        raise ConfigError(not_found(path, "fleet")) from exc
    except IsADirectoryError as exc:
        raise ConfigError(f"{path}: is a directory, not a fleet file (TOML)") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read it ({exc.strerror})") from exc
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ConfigError(f"{path}: {exc}{_hint(exc)}") from exc
    if not fleet.vehicles:
        raise ConfigError(f"{path}: a fleet needs at least one [[vehicles]] entry (id, target), "
                          f"got none - at `$.vehicles`")
    return fleet


def load_config(path: str | Path, vehicle_id: int) -> CompanionConfig:
    """Read the fleet file, apply vehicle ``vehicle_id``'s overrides, check every value."""
    path = resolve(path, "fleet")
    where = f"{path} (vehicle {vehicle_id})"
    fleet = read_fleet_file(path)
    ids = sorted(v.id for v in fleet.vehicles)
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{path}: vehicle ids must be unique - at `$.vehicles`")
    entry = next((v for v in fleet.vehicles if v.id == vehicle_id), None)
    if entry is None:
        raise ConfigError(f"{path}: vehicle {vehicle_id} is not in the fleet {ids} - at `$.vehicles`")
    route = formation_route(fleet, entry.formation or "", str(path))
    merged = {
        "fleet": msgspec.to_builtins(fleet.fleet),
        "vehicle_id": vehicle_id,
        "formation": entry.formation or "",
        "members": sorted(v.id for v in fleet.vehicles if v.formation == entry.formation),
        "fleet_formations": {v.id: v.formation or "" for v in fleet.vehicles},
        "target": route.final_target(vehicle_id),
        "start": entry.start,
        "waypoints": msgspec.to_builtins(list(route.waypoints)),
        "slots": {v: list(slot) for v, slot in route.slots.items()},
        "member_starts": {v.id: list(v.start) for v in fleet.vehicles
                          if v.start is not None and v.id in route.members},
        "mavlink_url": entry.mavlink_url or default_mavlink_url(vehicle_id),
        "fence": msgspec.to_builtins(fleet.fence),
        **{table: {**getattr(fleet, table), **getattr(entry, table)}
           for table in ("zenoh", "control", "mission", "limits", "adsb", "clock", "gcs")},
    }
    adsb = merged["adsb"]  # the fleet's own ADS-B Out is never an obstacle
    for key, own in (("ignore_icao", [v.icao_address for v in fleet.vehicles]),
                     ("ignore_callsigns", [v.callsign for v in fleet.vehicles])):
        given = adsb.get(key, [])
        if isinstance(given, list):  # else left for the check to name
            adsb[key] = [*given, *(x for x in own if x is not None)]
    _resolve_tls_paths(merged["zenoh"], path.parent)
    sources = {v.id: {**fleet.mission, **v.mission}.get("source", "fleet")
               for v in fleet.vehicles if v.id in merged["members"]}
    if len(set(sources.values())) > 1:
        raise ConfigError(f"{where}: the members of formation {merged['formation']!r} differ "
                          f"in [mission] source ({sources}): a formation has one route, so "
                          f"give every member the same - at `$.mission.source`")
    if sources[vehicle_id] == "px4":
        merged["operator_zenoh"] = msgspec.to_builtins(_leader_zenoh(path, fleet, where))
    elif isinstance(merged.get("fence"), dict) and merged["fence"].get("from_px4") is True:
        merged["operator_zenoh"] = msgspec.to_builtins(_leader_zenoh(
            path, fleet, where, "[fence] from_px4: the leader publishes its PX4's new fence"))
    return _checked(merged, CompanionConfig, check, where)


def _leader_zenoh(path: Path, fleet: FleetFile, where: str,
                  what: str = "[mission] source = \"px4\": the leader publishes its PX4's "
                              "mission") -> ZenohSettings:
    """``[operator]``'s bus for a leader that publishes its PX4's mission: only the mission
    role may put a command (the access control), so its credentials must be the mission
    role's, not a vehicle's (ConfigError saying what to give)."""
    table = {**fleet.zenoh, **fleet.operator.zenoh}
    _resolve_tls_paths(table, path.parent)
    settings = _checked(table, ZenohSettings, check_zenoh, f"{where} [operator]")
    if not settings.insecure:
        from .pki import role_of

        cert = Path(settings.tls_certificate)
        role = role_of(cert) if cert.is_file() else None
        if role != "mission":
            raise ConfigError(
                f"{where}: {what} as a command, which only the mission role may put; [operator] zenoh names "
                f"{'no readable certificate' if role is None else f'a {role!r} certificate'} "
                f"({cert}); give it the mission role's (`companion pki issue mission`) "
                f"- at `$.operator.zenoh.tls_certificate`")
    return settings


def formation_route(fleet: FleetFile, formation: str, where: str):  # type: ignore[no-untyped-def]
    """The route of ``formation`` ("" the unnamed one) in a fleet file (a
    :class:`companion.routes.Route`); ConfigError naming the key."""
    from .routes import RouteError, build_route

    names = {v.formation or "" for v in fleet.vehicles}
    for i, r in enumerate(fleet.routes):
        if r.formation not in names:
            raise ConfigError(f"{where}: no vehicle flies in formation {r.formation!r} (the "
                              f"fleet's: {sorted(names)}) - at `$.routes[{i}].formation`")
    found = [(i, r) for i, r in enumerate(fleet.routes) if r.formation == formation]
    if len(found) > 1:
        raise ConfigError(f"{where}: two routes for formation {formation!r} - at `$.routes`")
    members = [v for v in fleet.vehicles if (v.formation or "") == formation]
    key = f"$.routes[{found[0][0]}]" if found else "$.vehicles"
    try:
        return build_route(found[0][1] if found else None, [v.id for v in members],
                           {v.id: v.target for v in members}, {v.id: v.start for v in members},
                           key)
    except RouteError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


_T = TypeVar("_T")


def _checked(raw: dict[str, Any], kind: type[_T], checker: Callable[[_T], list[str]],
             where: str) -> _T:
    """``raw`` as a ``kind``, with every problem ``checker`` finds raised, naming ``where``."""
    try:
        value = msgspec.convert(raw, kind)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{where}: {exc}{_hint(exc)}") from exc
    problems = checker(value)
    if problems:
        raise ConfigError(f"{where}: " + "; ".join(problems))
    return value


def load_fleet_zenoh(path: str | Path) -> ZenohSettings:
    """The fleet file's top-level [zenoh] alone: the bus as a non-vehicle (a monitor) joins it,
    with the top level's credentials, not a vehicle's."""
    path = Path(path)
    table = dict(read_fleet_file(path).zenoh)
    _resolve_tls_paths(table, path.parent)
    return _checked(table, ZenohSettings, check_zenoh, str(path))


def load_operator_zenoh(path: str | Path) -> ZenohSettings:
    """The bus as ``companion mission`` joins it: the top-level [zenoh] with ``[operator]
    zenoh`` over it (the mission role's credentials)."""
    path = Path(path)
    fleet = read_fleet_file(path)
    table = {**fleet.zenoh, **fleet.operator.zenoh}
    _resolve_tls_paths(table, path.parent)
    return _checked(table, ZenohSettings, check_zenoh, f"{path} [operator]")


def _resolve_tls_paths(zenoh: dict[str, Any], folder: Path) -> None:
    for key in ("tls_ca", "tls_certificate", "tls_private_key"):
        value = zenoh.get(key)
        if isinstance(value, str) and value and not Path(value).is_absolute():
            zenoh[key] = str(folder / value)


def check_zenoh(z: ZenohSettings) -> list[str]:
    """Bus problems: secured unless explicitly insecure, TLS endpoints when secured."""
    tls = {"tls_ca": z.tls_ca, "tls_certificate": z.tls_certificate,
           "tls_private_key": z.tls_private_key}
    if z.insecure:
        return ["insecure = true with TLS credentials: choose one - at `$.zenoh.insecure`"] \
            if any(tls.values()) else []
    missing = [key for key, value in tls.items() if not value]
    problems = [f"the bus needs credentials ({', '.join(missing)}: see `companion pki` and README "
                f"\"Security\") or an explicit insecure = true - at `$.zenoh.{missing[0]}`"] \
        if missing else []
    for key, endpoints in (("connect", z.connect), ("listen", z.listen)):
        problems += [f"a secured bus speaks TLS only: expected tls/HOST:PORT, got {e!r} "
                     f"- at `$.zenoh.{key}`" for e in endpoints if not e.startswith("tls/")]
    return problems


def check(c: CompanionConfig) -> list[str]:
    """Every value problem, each naming its key (empty when the config can fly)."""
    problems = []
    ctl = c.control
    if ctl.staleness_s > ctl.forget_s:
        problems.append(f"need staleness_s ({ctl.staleness_s}) <= forget_s ({ctl.forget_s}): a "
                        f"silent member leaves the formation before it is forgotten "
                        f"- at `$.control.staleness_s`")
    if ctl.history_s < ctl.staleness_s + ctl.snapshot_lag_s:
        problems.append(f"need history_s ({ctl.history_s}) >= staleness_s + snapshot_lag_s "
                        f"({ctl.staleness_s + ctl.snapshot_lag_s:g}): snapshots look that far "
                        f"back - at `$.control.history_s`")
    if ctl.telemetry_timeout_s < 1.0 / ctl.rate_hz:
        problems.append(f"need telemetry_timeout_s ({ctl.telemetry_timeout_s}) >= one tick "
                        f"(1/rate_hz = {1.0 / ctl.rate_hz:g} s) - at `$.control.telemetry_timeout_s`")
    for i, name in enumerate([c.fleet.name, *c.fleet.admit]):
        if name.startswith(REPLAY_PREFIX):
            where = "$.fleet.name" if i == 0 else f"$.fleet.admit[{i - 1}]"
            problems.append(f"{name!r}: fleet names starting with {REPLAY_PREFIX!r} are a "
                            f"replay's, which no live fleet may fly as or admit - at `{where}`")
    lat, lon, _ = c.fleet.origin
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        problems.append(f"latitude must be in [-90, 90] and longitude in [-180, 180], got "
                        f"{lat}, {lon} - at `$.fleet.origin`")
    if (why := mavlink_url_problem(c.mavlink_url)) is not None:
        problems.append(f"{why} - at `$.mavlink_url`")
    problems += [f"{why} - at `$.{key}`" for key, why in altitude_problems(
        {"start": c.start, "target": c.target}, c.limits.min_altitude_m, c.limits.max_altitude_m)]
    if c.waypoints:
        from .routes import Route, route_problems

        route = Route(tuple(sorted(c.slots)), tuple(c.waypoints), c.slots)
        problems += [f"{why} - at `$.routes`" for why in route_problems(
            route, c.limits.min_altitude_m, c.limits.max_altitude_m,
            fence=None if c.fence.problems() else c.fence.to_fence())]
    problems += [f"{why.partition(': ')[2]} - at `{why.partition(': ')[0]}`"
                 for why in c.fence.problems()]
    if not c.fence.problems():
        from .geofence import fence_refusal

        for key in ("start", "target"):
            if (why := fence_refusal(c.fence.to_fence(), {key: getattr(c, key)})) is not None:
                problems.append(f"{why} - at `$.{key}`")
    problems += check_zenoh(c.zenoh)
    if c.zenoh.mode == "client" and not c.zenoh.connect:
        problems.append("client mode needs at least one endpoint - at `$.zenoh.connect`")
    try:
        c.limits.to_params(c.period_s)
    except ValueError as exc:
        problems.append(f"{exc} - at `$.limits`")
    return problems


def avoidance_params(c: CompanionConfig):  # type: ignore[no-untyped-def]
    """The core's parameters of a checked config: its ``[limits]`` and its ``[fence]``."""
    from dataclasses import replace

    return replace(c.limits.to_params(c.period_s), fence=c.fence.to_fence())


#: MAVSDK's connection strings (``add_any_connection``): network links take a host and a port,
#: serial links a device and, optionally, a baud rate.
MAVLINK_URL_FORMS = ("udpin://HOST:PORT", "udpout://HOST:PORT", "tcpin://HOST:PORT",
                     "tcpout://HOST:PORT", "serial://DEVICE[:BAUD]",
                     "serial_flowcontrol://DEVICE[:BAUD]")
_HOSTNAME = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                       r"(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")
_DEVICE = re.compile(r"^(/[A-Za-z0-9_.+-]+)+$|^COM[1-9][0-9]{0,2}$")
_MAX_BAUD = 20_000_000


def mavlink_url_problem(url: str) -> str | None:
    """None when ``url`` is one of MAVSDK's connection strings, else what is wrong and the
    accepted forms. Strict on purpose: the string reaches ``mavsdk_server``'s command line."""
    forms = ", ".join(MAVLINK_URL_FORMS)

    def bad(why: str) -> str:
        return f"mavlink_url {url!r}: {why}; MAVSDK accepts {forms}"

    scheme, sep, rest = url.partition("://")
    if not sep:
        return bad("no scheme")
    if scheme in ("udpin", "udpout", "tcpin", "tcpout"):
        host, colon, port = rest.rpartition(":")
        if not colon or not port.isdigit() or not 1 <= int(port) <= 65535:
            return bad("the port must be a number in 1..65535")
        if host.startswith("[") and host.endswith("]"):
            try:
                ipaddress.IPv6Address(host[1:-1])
            except ValueError:
                return bad(f"{host} is no IPv6 address")
            return None
        try:
            ipaddress.IPv4Address(host)
            return None
        except ValueError:
            pass
        if host.replace(".", "").isdigit() or not _HOSTNAME.match(host):
            return bad(f"{host!r} is no IPv4 address, [IPv6] address or host name")
        return None
    if scheme in ("serial", "serial_flowcontrol"):
        device, colon, baud = rest.rpartition(":")
        if not colon:
            device, baud = rest, ""
        if baud and not (baud.isdigit() and 1 <= int(baud) <= _MAX_BAUD):
            return bad(f"the baud rate must be a number in 1..{_MAX_BAUD}")
        if not _DEVICE.match(device):
            return bad(f"{device!r} is no device path (/dev/ttyUSB0) or COM port")
        return None
    return bad(f"unknown scheme {scheme!r}")


_LOOPBACK_NAMES = ("localhost",)


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh locator ``PROTOCOL/HOST:PORT[#...|?...]`` ("" if it has none)."""
    address = endpoint.partition("/")[2].split("#")[0].split("?")[0]
    host = address.rpartition(":")[0] if ":" in address else address
    return host[1:-1] if host.startswith("[") and host.endswith("]") else host


def listen_warnings(z: ZenohSettings) -> list[str]:
    """What a secured bus's ``listen`` exposes: an endpoint that is not loopback is reachable
    from the network (every interface for 0.0.0.0 or [::]). Mutual TLS still decides who
    joins, but the port is open to anyone to probe; a companion whose peers and router run on
    the same machine needs only 127.0.0.1. Advice, not an error: a router or a companion that
    peers on other hosts connect to must listen on the network. (An insecure bus is warned
    about as a whole.)"""
    if z.insecure:
        return []
    warnings = []
    for endpoint in z.listen:
        host = endpoint_host(endpoint)
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host in _LOOPBACK_NAMES
        if not loopback:
            where = "every interface" if host in ("0.0.0.0", "::", "") else f"{host}"
            warnings.append(f"listen {endpoint!r} is reachable from the network ({where}), "
                            f"not loopback only: any host can reach the port (mutual TLS still "
                            f"decides who joins); use 127.0.0.1 unless peers on other hosts "
                            f"must connect here - at `$.zenoh.listen`")
    return warnings
