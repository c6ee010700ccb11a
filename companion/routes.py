"""Routes: where a formation's reference point goes, waypoint by waypoint, and the shape it
flies in (each member's slot, an offset from the reference point).

The frame of a slot is the fleet's local NED, not one turned with the leg's heading. Why: a
shape in NED translates rigidly from leg to leg, so a turn at a waypoint moves every slot by the
same vector and no member crosses another's path to keep its place (turned with the heading, a
line abreast turning 90° swaps its ends through the middle, every turn); the slots' heights
stay heights; and every member derives every member's target from the same few numbers, with
no heading computed from states that differ in the last bit between processes. A shape that
should face the other way is a ``shape`` command (slots re-assigned for the least travel).

Agreement: every member holds the same :class:`Route` (the fleet file's, or one a command
set, acting on one tick for all) and the same progress along it (:class:`RouteProgress`: the
waypoint index and the time the formation arrived). The formation's snapshot is decided with
every member's target taken from that progress (:func:`retarget`), not from what each member
published, so no group decides on targets of two waypoints or two shapes; the targets are in
the digest the shared combination is kept under (:mod:`companion.plans`), so a member whose
progress differs combines on its own. The formation advances when, on the snapshot it decides
on, every member is within the waypoint's acceptance radius of its slot (and the hold time has
passed): the same snapshot for every member, so the same tick. A member that missed that
snapshot (it flew alone that tick) catches up from the route key (``route_id``, ``waypoint``)
the others publish in their states (:meth:`RouteProgress.merge`: the index only grows).
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import msgspec
import numpy as np

from .avoidance import Fence
from .scenario import MAX_SLOTS, MAX_WAYPOINTS, RouteSpec, Scenario, WaypointSpec, altitude_problems
from .structs import Vec3

__all__ = ["Route", "RouteError", "RouteProgress", "assign_slots", "build_route",
           "load_route_file", "load_shape_file", "route_problems", "retarget",
           "scenario_routes"]

#: A given ``target`` and the route's last waypoint plus slot may differ by this much (m).
TARGET_MATCH_M = 1e-6


class RouteError(ValueError):
    """A route or shape that cannot be flown; the message says what to fix."""


@dataclass(frozen=True)
class Route:
    """A formation's route: waypoints for its reference point and every member's slot."""

    members: tuple[int, ...]
    waypoints: tuple[WaypointSpec, ...]
    #: Member id -> offset from the reference point (fleet frame, NED m).
    slots: Mapping[int, Vec3]
    #: 0: the fleet file's (or scenario's); else the sequence number of the command that set it.
    route_id: int = 0
    #: A one-leg route built from the members' targets keeps them as given: centroid plus
    #: offset may differ from a target in the last bit, and a fleet file's flight would change.
    given: Mapping[int, Vec3] | None = None

    def reference(self, index: int) -> Vec3:
        return tuple(map(float, self.waypoints[min(index, len(self.waypoints) - 1)].ned_m))  # type: ignore[return-value]

    def target(self, index: int, vehicle: int) -> Vec3:
        if self.given is not None:
            return self.given[vehicle]
        r, s = self.reference(index), self.slots[vehicle]
        return r[0] + s[0], r[1] + s[1], r[2] + s[2]

    def final_target(self, vehicle: int) -> Vec3:
        return self.target(len(self.waypoints) - 1, vehicle)

    def radius_m(self, index: int, default_m: float) -> float:
        r = self.waypoints[min(index, len(self.waypoints) - 1)].acceptance_radius_m
        return default_m if r is None else r

    def speed_mps(self, index: int) -> float | None:
        return self.waypoints[min(index, len(self.waypoints) - 1)].speed_mps


def _centroid(points: Sequence[Sequence[float]]) -> Vec3:
    a = np.asarray(points, dtype=float).reshape(-1, 3)
    c = a.mean(axis=0)
    return float(c[0]), float(c[1]), float(c[2])


def _offsets(points: Mapping[int, Sequence[float]], centre: Vec3) -> dict[int, Vec3]:
    return {v: (p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]) for v, p in points.items()}


def build_route(spec: RouteSpec | None, members: Sequence[int],
                targets: Mapping[int, Sequence[float] | None],
                starts: Mapping[int, Sequence[float] | None], where: str = "") -> Route:
    """The route of a formation of ``members`` (sorted ids) from its ``[[routes]]`` entry, or
    (None) the one-leg route of its targets: the reference is their centroid, each slot a
    target's offset from it. RouteError naming ``where``."""
    members = tuple(sorted(members))
    if spec is None:
        missing = [v for v in members if targets.get(v) is None]
        if missing:
            raise RouteError(f"{where}: vehicles {missing} have no target and their formation no "
                             f"[[routes]] entry; give each a target, or the formation a route")
        centre = _centroid([targets[v] for v in members])  # type: ignore[misc]
        return Route(members, (WaypointSpec(centre),),
                     _offsets({v: targets[v] for v in members}, centre),  # type: ignore[misc]
                     given={v: tuple(map(float, targets[v])) for v in members})  # type: ignore[misc]
    if spec.shape is not None:
        if len(spec.shape) != len(members):
            raise RouteError(f"{where}.shape: {len(spec.shape)} slots for the {len(members)} "
                             f"members {list(members)}: give one slot per member, in member "
                             f"order (sorted ids)")
        slots = {v: tuple(map(float, s)) for v, s in zip(members, spec.shape)}
    elif all(targets.get(v) is not None for v in members):
        slots = _offsets({v: targets[v] for v in members},  # type: ignore[misc]
                         _centroid([targets[v] for v in members]))  # type: ignore[misc]
    elif all(starts.get(v) is not None for v in members):
        slots = _offsets({v: starts[v] for v in members},  # type: ignore[misc]
                         _centroid([starts[v] for v in members]))  # type: ignore[misc]
    else:
        raise RouteError(f"{where}.shape: needed (the members have neither every target nor "
                         f"every start to take the shape from)")
    route = Route(members, tuple(spec.waypoints), slots)  # type: ignore[arg-type]
    for v in members:
        given = targets.get(v)
        if given is not None and math.dist(given, route.final_target(v)) > TARGET_MATCH_M:
            raise RouteError(f"{where}: vehicle {v}'s target {list(given)} is not the route's "
                             f"last waypoint plus its slot {list(route.final_target(v))}; leave "
                             f"the target out (the route sets it)")
    return route


def route_problems(route: Route, floor_m: float | None, ceiling_m: float | None,
                   first: int = 0, fence: Fence | None = None) -> list[str]:
    """Why the route cannot be flown from waypoint ``first`` on (empty: it can): a number not
    finite, a member's target on or under the ground (d >= 0), beyond the altitude limits
    or outside the ``fence`` (nearer its edge than its margin: never reached)."""
    problems = []
    if not route.waypoints:
        return ["the route has no waypoints"]
    if len(route.waypoints) > MAX_WAYPOINTS:
        return [f"the route has {len(route.waypoints)} waypoints, more than {MAX_WAYPOINTS}"]
    for k, w in enumerate(route.waypoints):
        numbers = [*w.ned_m, *(x for x in (w.speed_mps, w.hold_s, w.acceptance_radius_m)
                               if x is not None)]
        if not all(math.isfinite(x) for x in numbers):
            problems.append(f"waypoint {k} {list(w.ned_m)} has a number that is not finite "
                            f"(NaN or inf)")
        elif (w.speed_mps is not None and w.speed_mps <= 0) or w.hold_s < 0 or (
                w.acceptance_radius_m is not None and w.acceptance_radius_m <= 0):
            problems.append(f"waypoint {k}: speed and acceptance radius must be > 0, hold >= 0")
    if any(not all(map(math.isfinite, s)) for s in route.slots.values()):
        problems.append("a slot has a number that is not finite (NaN or inf)")
    if problems:
        return problems
    for k in range(first, len(route.waypoints)):
        for v in route.members:
            t = route.target(k, v)
            if t[2] >= 0.0:
                problems.append(f"waypoint {k}: vehicle {v}'s slot target {[round(x, 3) for x in t]}"
                                f" is not above the fleet origin's altitude (d = {t[2]:g} >= 0): "
                                f"on or under the ground")
            problems += [f"waypoint {k}: vehicle {v}: {why}" for _, why in
                         altitude_problems({"target": t}, floor_m, ceiling_m)]
            if fence is not None:
                problems += [f"waypoint {k}: vehicle {v}: {why}" for why in _fence_problems(fence, t)]
    return problems


def _fence_problems(fence: Fence, target: Sequence[float]) -> list[str]:
    """Why a slot target cannot be flown to inside ``fence`` (empty: it can): outside it, or
    nearer its edge than its margin, where no stopping path may go."""
    clearance = float(fence.clearance_m(np.asarray(target[:2], dtype=float)[None])[0])
    if clearance >= fence.margin_m:
        return []
    where = (f"{-clearance:.1f} m outside the fence" if clearance < 0 else
             f"{clearance:.1f} m inside the fence's edge, nearer than its margin "
             f"{fence.margin_m:g} m")
    return [f"target {[round(x, 3) for x in target]} is {where}: the vehicle could never "
            f"reach it; move the waypoint (or the slot) inside the fence"]


def scenario_routes(s: Scenario) -> dict[str, Route]:
    """Every formation's route in a scenario ("" is the unnamed formation); RouteError."""
    members: dict[str, list[int]] = {}
    for v in s.vehicles:
        members.setdefault(v.formation or "", []).append(v.id)
    specs: dict[str, RouteSpec] = {}
    for i, r in enumerate(s.routes):
        if r.formation not in members:
            raise RouteError(f"$.routes[{i}].formation: no vehicle flies in formation "
                             f"{r.formation!r} (the scenario's: {sorted(members)})")
        if r.formation in specs:
            raise RouteError(f"$.routes[{i}].formation: a second route for {r.formation!r}")
        specs[r.formation] = r
    targets = {v.id: v.target for v in s.vehicles}
    starts = {v.id: v.start for v in s.vehicles}
    routes = {}
    for name, ids in members.items():
        i = next((k for k, r in enumerate(s.routes) if r.formation == name), None)
        where = f"$.routes[{i}]" if i is not None else "$.vehicles"
        routes[name] = build_route(specs.get(name), ids, targets, starts, where)
        problems = route_problems(routes[name], s.limits.min_altitude_m, s.limits.max_altitude_m,
                                  fence=s.params().fence)
        if problems:
            raise RouteError(f"{where}: " + "; ".join(problems))
    return routes


# ---- shapes --------------------------------------------------------------------------------
def assign_slots(current: Mapping[int, Sequence[float]], slots: Sequence[Sequence[float]]
                 ) -> dict[int, Vec3]:
    """Each member's slot in a new shape, for the least total travel from its ``current``
    slot: scipy's ``linear_sum_assignment`` (the Hungarian problem, solved exactly) on the
    distances between old and new slots. The same inputs give the same answer in every member,
    so each computes it itself. RouteError when the shape has fewer slots than members."""
    from scipy.optimize import linear_sum_assignment

    ids = sorted(current)
    if len(slots) < len(ids):
        raise RouteError(f"the shape has {len(slots)} slots for {len(ids)} members {ids}: it "
                         f"needs at least one slot per member")
    old = np.array([current[v] for v in ids], dtype=float).reshape(-1, 3)
    new = np.array(slots, dtype=float).reshape(-1, 3)
    if not (np.all(np.isfinite(old)) and np.all(np.isfinite(new))):
        raise RouteError("a slot has a number that is not finite (NaN or inf)")
    cost = np.linalg.norm(old[:, None, :] - new[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(cost)
    return {ids[r]: tuple(map(float, new[c])) for r, c in zip(rows, cols)}  # type: ignore[misc]


class _ShapeFile(msgspec.Struct, forbid_unknown_fields=True):
    slots: list[tuple[float, float, float]]


class _RouteFile(msgspec.Struct, forbid_unknown_fields=True):
    waypoints: list[WaypointSpec]


def load_shape_file(path: str | Path) -> list[Vec3]:
    """A shape file: ``slots = [[n, e, d], ...]`` (TOML), offsets from the reference point in
    NED m, in no particular order (the members are assigned to them). RouteError."""
    try:
        shape = msgspec.toml.decode(Path(path).read_bytes(), type=_ShapeFile)
    except OSError as exc:
        raise RouteError(f"{path}: cannot read it ({exc.strerror})") from exc
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise RouteError(f"{path}: {exc} (a shape file is slots = [[n, e, d], ...])") from exc
    if not shape.slots or len(shape.slots) > MAX_SLOTS:
        raise RouteError(f"{path}: give 1..{MAX_SLOTS} slots, got {len(shape.slots)}")
    if not all(math.isfinite(x) for s in shape.slots for x in s):
        raise RouteError(f"{path}: a slot has a number that is not finite (NaN or inf)")
    return [tuple(map(float, s)) for s in shape.slots]  # type: ignore[misc]


#: QGroundControl .plan commands a route takes: MAV_CMD_NAV_WAYPOINT (param1 hold s, param2
#: acceptance radius m) and MAV_CMD_NAV_LOITER_TIME (param1 loiter s); a first
#: MAV_CMD_NAV_TAKEOFF (QGroundControl starts every plan with one) is passed over, as the
#: formation a route is sent to is in the air already.
NAV_WAYPOINT, NAV_LOITER_TIME, NAV_TAKEOFF = 16, 19, 22


def load_route_file(path: str | Path, origin: Sequence[float]) -> list[WaypointSpec]:
    """The waypoints of a route file: the project's TOML (``[[waypoints]]`` as in a fleet
    file's ``[[routes]]``), or a QGroundControl ``.plan`` (JSON; its waypoints' latitude,
    longitude and altitude above home mapped into the fleet frame at ``origin``, the fleet
    file's). A .plan item other than a waypoint or a timed loiter is refused as a whole
    route, as are items given in another frame than global-relative-altitude. RouteError."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RouteError(f"{path}: cannot read it ({exc.strerror})") from exc
    if path.suffix.lower() == ".plan":
        return _plan_waypoints(path, data, origin)
    try:
        route = msgspec.toml.decode(data, type=_RouteFile)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        hint = " (every number must be finite and within the bounds in docs/operations.md)" \
            if "Expected `float`" in str(exc) else ""
        raise RouteError(f"{path}: {exc}{hint}") from exc
    if not route.waypoints:
        raise RouteError(f"{path}: no [[waypoints]]")
    return route.waypoints


def _plan_waypoints(path: Path, data: bytes, origin: Sequence[float]) -> list[WaypointSpec]:
    try:
        plan = json.loads(data)
        items = plan["mission"]["items"]
    except (ValueError, KeyError, TypeError) as exc:
        raise RouteError(f"{path}: not a QGroundControl plan (JSON with mission.items): "
                         f"{exc}") from exc
    if not isinstance(items, list) or not items or len(items) > MAX_WAYPOINTS:
        raise RouteError(f"{path}: mission.items must list 1..{MAX_WAYPOINTS} items")
    waypoints: list[WaypointSpec] = []
    for k, item in enumerate(items):
        where = f"{path}: mission.items[{k}]"
        if not isinstance(item, dict) or item.get("type") != "SimpleItem":
            raise RouteError(f"{where}: only SimpleItem items (no surveys or patterns) are "
                             f"flown as a route; the whole plan is refused")
        command, frame, params = item.get("command"), item.get("frame"), item.get("params")
        if k == 0 and command == NAV_TAKEOFF:
            continue
        if command not in (NAV_WAYPOINT, NAV_LOITER_TIME):
            raise RouteError(f"{where}: command {command} is not a waypoint (16) or a timed "
                             f"loiter (19); the whole plan is refused")
        if frame != 3:
            raise RouteError(f"{where}: frame {frame}: only MAV_FRAME_GLOBAL_RELATIVE_ALT (3) is "
                             f"taken (altitude above home = the fleet origin's)")
        if not (isinstance(params, list) and len(params) == 7):
            raise RouteError(f"{where}: params must be 7 numbers")
        try:
            p = [math.nan if x is None else float(x) for x in params]
        except (TypeError, ValueError) as exc:
            raise RouteError(f"{where}: params must be numbers") from exc
        lat, lon, alt = p[4], p[5], p[6]
        if not all(map(math.isfinite, (lat, lon, alt))):
            raise RouteError(f"{where}: latitude, longitude, altitude must be finite numbers")
        n, e = _north_east(origin, lat, lon)
        hold = p[0] if math.isfinite(p[0]) and p[0] > 0 else 0.0
        radius = p[1] if command == NAV_WAYPOINT and math.isfinite(p[1]) and p[1] > 0 else None
        waypoints.append(WaypointSpec((n, e, -alt), hold_s=hold, acceptance_radius_m=radius))
    if not waypoints:
        raise RouteError(f"{path}: no waypoint after the takeoff: nothing to fly")
    return waypoints


#: The mean Earth radius of the fleet frame's projection (companion.link.FrameMap's).
EARTH_RADIUS_M = 6371000.0


def _north_east(origin: Sequence[float], lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """The fleet frame's north and east of a latitude and longitude: the equirectangular
    projection around the origin that :class:`companion.link.FrameMap` maps vehicles by."""
    lat0, lon0 = origin[0], origin[1]
    return (math.radians(lat_deg - lat0) * EARTH_RADIUS_M,
            math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0)))


# ---- progress along a route ----------------------------------------------------------------
class RouteProgress:
    """Where a formation is on its route: the waypoint index and since when every member has
    been at it (for its hold). Pure: the daemon gives it the snapshots it decides on."""

    def __init__(self, route: Route) -> None:
        self.route = route
        self.index = 0
        self.arrived_s: float | None = None

    @property
    def key(self) -> tuple[int, int]:
        """What a member publishes of its progress: (route id, waypoint index)."""
        return self.route.route_id, self.index

    @property
    def at_last(self) -> bool:
        return self.index >= len(self.route.waypoints) - 1

    def target(self, vehicle: int) -> Vec3:
        return self.route.target(self.index, vehicle)

    def retask(self, route: Route) -> None:
        """Fly ``route`` from its first waypoint (a command's, on its effective tick)."""
        self.route, self.index, self.arrived_s = route, 0, None

    def merge(self, heard: Iterable[tuple[int, int]]) -> bool:
        """Take a later waypoint of this route that a member published (it advanced on a
        snapshot this member did not decide on); True when the index moved."""
        ahead = max((w for r, w in heard if r == self.route.route_id and w > self.index),
                    default=None)
        if ahead is None:
            return False
        self.index, self.arrived_s = min(ahead, len(self.route.waypoints) - 1), None
        return True

    def observe(self, time_s: float, ids: Sequence[int], positions: np.ndarray,
                default_radius_m: float) -> bool:
        """Advance when every member of a snapshot (``ids``, ``positions`` as of ``time_s``)
        is within the waypoint's acceptance radius of its slot and its hold has passed; the
        last waypoint is not left (the daemon's arrival takes over). True when advanced."""
        if self.at_last or not ids:
            return False
        radius = self.route.radius_m(self.index, default_radius_m)
        slots = [self.route.slots.get(v) for v in ids]
        if any(s is None for s in slots):
            return False
        ref = np.asarray(self.route.reference(self.index))
        gaps = np.linalg.norm(np.asarray(positions) - (ref + np.asarray(slots)), axis=1)
        if not np.all(gaps <= radius):
            self.arrived_s = None
            return False
        if self.arrived_s is None:
            self.arrived_s = time_s
        if time_s - self.arrived_s + 1e-9 < self.route.waypoints[self.index].hold_s:
            return False
        self.index, self.arrived_s = self.index + 1, None
        return True


_RETARGETED: OrderedDict[tuple[int, bytes], tuple[object, object]] = OrderedDict()
_KEEP = 64


_ROUTE_TARGETS: OrderedDict[tuple[int, int, tuple[int, ...]], tuple[Route, np.ndarray, np.ndarray]] \
    = OrderedDict()


def _route_targets(route: Route, index: int, ids: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The targets ``route`` gives members ``ids`` at waypoint ``index`` (rows of zeros for
    members without a slot) and which have a slot: computed once per route, waypoint and
    member set, not twice a tick (retarget runs on the decided and on the planned snapshot,
    and ``Route.target`` per member was a tenth of a formation tick at 32). Kept with the
    route, so its id is not reused while kept; never written into."""
    key = (id(route), index, tuple(ids))
    kept = _ROUTE_TARGETS.get(key)
    if kept is not None and kept[0] is route:
        return kept[1], kept[2]
    has = np.array([v in route.slots for v in ids], dtype=bool)
    at = np.array([route.target(index, v) if v in route.slots else (0.0, 0.0, 0.0) for v in ids],
                  dtype=float).reshape(-1, 3)
    at.flags.writeable = has.flags.writeable = False
    _ROUTE_TARGETS[key] = (route, at, has)
    while len(_ROUTE_TARGETS) > _KEEP:
        _ROUTE_TARGETS.popitem(last=False)
    return at, has


def retarget(snap, progress: RouteProgress):  # type: ignore[no-untyped-def]
    """``snap`` (a :class:`companion.fleetview.Snapshot`) with every member's target from
    ``progress`` (members without a slot keep what they published). The same object for the
    same snapshot and targets in this process (the daemons of a pack share one), which is what
    :class:`companion.plans.Combinations` keeps its work by; ``snap`` itself when nothing
    changes."""
    published = snap.state.target_ned_m
    at, has = _route_targets(progress.route, progress.index, snap.ids)
    targets = at.copy() if has.all() else np.where(has[:, None], at, published)
    if np.array_equal(targets, published):
        return snap
    key = (id(snap), targets.tobytes())
    kept = _RETARGETED.get(key)
    if kept is not None and kept[0] is snap:
        return kept[1]
    new = replace(snap, state=replace(snap.state, target_ned_m=targets))
    _RETARGETED[key] = (snap, new)  # holding snap: its id is not reused while kept
    while len(_RETARGETED) > _KEEP:
        _RETARGETED.popitem(last=False)
    return new


def waypoint_row(w: WaypointSpec) -> tuple[float, float, float, float, float, float]:
    """A waypoint as a ``route`` command carries it (:data:`companion.schema.WaypointRow`)."""
    return (*map(float, w.ned_m), w.speed_mps or 0.0, w.hold_s,
            w.acceptance_radius_m or 0.0)  # type: ignore[return-value]


def waypoint_of(row: Sequence[float]) -> WaypointSpec:
    """The waypoint a command's row stands for (0 speed or radius: the default); its numbers
    are checked by :func:`route_problems`."""
    n, e, d, speed, hold, radius = row
    return WaypointSpec((n, e, d), speed if speed != 0.0 else None, hold,
                        radius if radius != 0.0 else None)


# ---- a member's route, retasked by commands ------------------------------------------------
class FormationRoute:
    """One member's route state: the fleet file's route, the one in force (a command's), the
    progress along it, and whether it is a ``return``. Every member of a formation holds the
    same, so every rule here gives every member the same answer."""

    def __init__(self, planned: Route, starts: Mapping[int, Sequence[float]],
                 floor_m: float | None, ceiling_m: float | None,
                 fence: Fence | None = None) -> None:
        #: The geofence every new route's targets must be inside (None: none).
        self.fence = fence
        self.planned = planned
        self.progress = RouteProgress(planned)
        self.starts = dict(starts)
        self.floor_m, self.ceiling_m = floor_m, ceiling_m
        #: The route in force is a ``return``'s: arriving ends it as ``on_return`` says.
        self.returning = False

    @classmethod
    def from_config(cls, cfg) -> FormationRoute:  # type: ignore[no-untyped-def]
        """From a :class:`companion.config.CompanionConfig` (one without a route: a one-leg
        route to its target, the other members' slots unknown)."""
        if cfg.waypoints and cfg.slots:
            planned = Route(tuple(sorted(cfg.slots)), tuple(cfg.waypoints),
                            {v: tuple(s) for v, s in cfg.slots.items()})
        else:
            planned = Route((cfg.vehicle_id,), (WaypointSpec(tuple(cfg.target)),),
                            {cfg.vehicle_id: (0.0, 0.0, 0.0)})
        return cls(planned, cfg.member_starts, cfg.limits.min_altitude_m,
                   cfg.limits.max_altitude_m, cfg.fence.to_fence())

    @property
    def route(self) -> Route:
        return self.progress.route

    def route_for(self, command) -> Route:  # type: ignore[no-untyped-def]
        """The route a retasking :class:`companion.schema.MissionCommand` sets; RouteError."""
        now, seq = self.route, command.seq
        if command.action == "goto":
            r, d = self.planned.reference(len(self.planned.waypoints) - 1), command.offset_ned_m
            point = (r[0] + d[0], r[1] + d[1], r[2] + d[2])
            return Route(now.members, (WaypointSpec(point),), now.slots, seq)
        if command.action == "route":
            try:
                rows = command.waypoint_rows()
            except ValueError as exc:
                raise RouteError(str(exc)) from None
            if not rows:
                raise RouteError("the route has no waypoints")
            if len(rows) > MAX_WAYPOINTS:
                raise RouteError(f"the route has {len(rows)} waypoints, more "
                                 f"than {MAX_WAYPOINTS}")
            return Route(now.members, tuple(map(waypoint_of, rows)), now.slots, seq)
        if command.action == "shape":
            try:
                new_slots = command.slot_rows()
            except ValueError as exc:
                raise RouteError(str(exc)) from None
            if len(new_slots) > MAX_SLOTS:
                raise RouteError(f"the shape has more than {MAX_SLOTS} slots")
            slots = assign_slots(now.slots, new_slots)
            return Route(now.members, now.waypoints[self.progress.index:], slots, seq)
        if command.action == "return":
            missing = [v for v in now.members if v not in self.starts]
            if missing:
                raise RouteError(f"vehicles {missing} have no start in the fleet file: there "
                                 f"is no start slot to return to")
            centre = _centroid([self.starts[v] for v in now.members])
            return Route(now.members, (WaypointSpec(centre),),
                         _offsets({v: self.starts[v] for v in now.members}, centre), seq)
        raise RouteError(f"{command.action} does not retask the formation")

    def problems(self, command) -> list[str]:  # type: ignore[no-untyped-def]
        """Why a retasking command must be refused (empty: it can be flown)."""
        try:
            route = self.route_for(command)
        except RouteError as exc:
            return [str(exc)]
        return route_problems(route, self.floor_m, self.ceiling_m, fence=self.fence)

    def apply(self, command) -> Route:  # type: ignore[no-untyped-def]
        """Fly the route ``command`` sets from its first waypoint (at its effective tick)."""
        route = self.route_for(command)
        self.progress.retask(route)
        self.returning = command.action == "return"
        return route

    def heard(self, view, snap) -> list[tuple[int, int]]:  # type: ignore[no-untyped-def]
        """The route keys the members of ``snap`` published in the states it holds."""
        keys = []
        for v in snap.ids:
            history = view.vehicles.get((view.fleet, v))
            state = history.at(snap.time_s) if history is not None else None
            if state is not None:
                keys.append((state.route_id, state.waypoint))
        return keys
