"""The geofence as an operator gives it: the ``[fence]`` table of a fleet file or a scenario,
PX4's geofence plan (downloaded with MAVSDK's ``mission_raw``), and the rule that a fence
which excludes a vehicle's own position is refused (docs/geofence.md).

The avoidance core takes the fence as :class:`companion.avoidance.Fence` (in
:class:`~companion.avoidance.AvoidanceParams`); this module only builds and checks one.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any

import msgspec

from .avoidance import Circle, Fence
from .structs import Strict as _Strict

__all__ = ["CircleSpec", "FenceRefused", "FenceSpec", "PolygonSpec", "download_px4_fence",
           "fence_from_flat", "fence_from_items", "fence_refusal", "fence_summary", "fence_to_flat",
           "load_fence_file"]

log = logging.getLogger(__name__)

#: Fleet-frame metres: finite, within 10,000 km (as the scenario's coordinates).
_Metres = Annotated[float, msgspec.Meta(ge=-1e7, le=1e7)]
_Radius = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
NorthEast = tuple[_Metres, _Metres]
#: Most vertices of one polygon (the self-intersection check is quadratic in them).
MAX_VERTICES = 1000
#: Most zones of one kind.
MAX_ZONES = 64
_Vertices = Annotated[list[NorthEast], msgspec.Meta(max_length=MAX_VERTICES)]

#: MAVLink's fence items (common.xml), as PX4 stores them in its geofence plan.
FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION = 5001, 5002
FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION = 5003, 5004
FENCE_RETURN_POINT = 5000
#: Tries of a geofence download at setup (a lost message on a loaded link), seconds between.
DOWNLOAD_ATTEMPTS, DOWNLOAD_RETRY_S = 3, 0.5


class PolygonSpec(_Strict):
    """``[[fence.exclusion]]``: one polygon."""

    #: The polygon's vertices in order around it, ``[north, east]`` m in the fleet's local
    #: NED frame (not closed: the last joins the first); at least 3, edges must not cross.
    vertices_ne_m: _Vertices


class CircleSpec(_Strict):
    """``[[fence.exclusion_circles]]``, ``[[fence.inclusion_circles]]``: one circle."""

    #: Centre, ``[north, east]`` m in the fleet's local NED frame.
    centre_ne_m: NorthEast
    #: Radius, m (> 0).
    radius_m: _Radius


class FenceSpec(_Strict):
    """``[fence]``: where the vehicles may fly, horizontally (prisms of every height; the
    altitude limits are ``[limits] min_altitude_m`` and ``max_altitude_m``). No zone: no fence.
    """

    #: The inclusion polygon, ``[[north, east], ...]`` m in the fleet's local NED frame, in
    #: order around it: every stopping path stays inside (empty: no inclusion polygon).
    inclusion_ne_m: _Vertices = []
    #: More inclusion zones, circles: with several inclusion zones a vehicle must be inside one
    #: of them (PX4's rule), not all.
    inclusion_circles: Annotated[list[CircleSpec], msgspec.Meta(max_length=MAX_ZONES)] = []
    #: Exclusion polygons: no stopping path may enter one.
    exclusion: Annotated[list[PolygonSpec], msgspec.Meta(max_length=MAX_ZONES)] = []
    #: Exclusion circles: no stopping path may enter one.
    exclusion_circles: Annotated[list[CircleSpec], msgspec.Meta(max_length=MAX_ZONES)] = []
    #: No stopping path may come nearer than this to a zone's edge, m (the vehicle's own size
    #: and how far it may miss its setpoints).
    margin_m: Annotated[float, msgspec.Meta(ge=0.0, le=1000.0)] = 1.0
    #: Also take the geofence plan stored in the vehicle's PX4 (uploaded by a ground station)
    #: at setup, in place of these zones: refused (these kept) if it excludes the vehicle; and
    #: in flight, the leader's new plan as the formation's fence command (needs
    #: ``[operator]``, the mission role's credential; docs/geofence.md).
    from_px4: bool = False

    def problems(self) -> list[str]:
        """Every problem of the zones, naming its key (``$.fence.exclusion[0]``)."""
        try:
            self.to_fence()
        except ValueError as exc:
            text = str(exc).removeprefix("invalid fence: ")
            return [f"$.fence.{_key(why)}" for why in text.split("; ")]
        return []

    def to_fence(self) -> Fence | None:
        """The core's fence (None: no zone); ValueError naming the zone."""
        fence = Fence(inclusion=(tuple(self.inclusion_ne_m),) if self.inclusion_ne_m else (),
                      exclusion=tuple(tuple(p.vertices_ne_m) for p in self.exclusion),
                      inclusion_circles=tuple(Circle(c.centre_ne_m, c.radius_m)
                                              for c in self.inclusion_circles),
                      exclusion_circles=tuple(Circle(c.centre_ne_m, c.radius_m)
                                              for c in self.exclusion_circles),
                      margin_m=self.margin_m)
        return fence if fence else None


def _key(why: str) -> str:
    """The config key of a :class:`Fence` problem: its ``inclusion[0]`` is the table's
    ``inclusion_ne_m``, ``exclusion[i]`` the ``[[fence.exclusion]]`` entry's vertices."""
    if why.startswith("inclusion[0]:"):
        return "inclusion_ne_m:" + why.removeprefix("inclusion[0]:")
    if why.startswith("exclusion["):
        index, _, rest = why.partition("]:")
        return f"{index}].vertices_ne_m:{rest}"
    return why


def fence_refusal(fence: Fence | None, positions: Mapping[str, Sequence[float] | None]
                  ) -> str | None:
    """Why ``fence`` must be refused (None: it may be flown): it excludes one of
    ``positions`` (name -> north, east, down m), e.g. the vehicle's own position; a vehicle
    outside its fence could only fly to get no farther out, never where it was sent."""
    if fence is None:
        return None
    reasons = [why for name, p in positions.items() if p is not None
               and (why := fence.outside_reason(p, name)) is not None]
    return "; ".join(reasons) if reasons else None


class FenceRefused(ValueError):
    """A geofence plan that cannot be turned into a fence; the message says which item."""


def fence_from_items(items: Sequence[Any], origin: Sequence[float], margin_m: float
                     ) -> Fence | None:
    """PX4's geofence plan items (MISSION_ITEM_INT's fields: ``command``, ``param1``, ``x``,
    ``y`` in degrees x 1e7) as a fence in the fleet frame around ``origin`` (None: the plan
    is empty); FenceRefused naming the item.

    A polygon is ``param1`` consecutive vertex items of one kind; a circle one item whose
    ``param1`` is its radius. The return point is not a zone and is skipped."""
    from .routes import _north_east  # the projection the fleet frame maps vehicles by

    inclusion: list[tuple[tuple[float, float], ...]] = []
    exclusion: list[tuple[tuple[float, float], ...]] = []
    circles: dict[int, list[Circle]] = {FENCE_CIRCLE_INCLUSION: [], FENCE_CIRCLE_EXCLUSION: []}
    k = 0
    while k < len(items):
        item = items[k]
        command = int(item.command)
        lat, lon = int(item.x) / 1e7, int(item.y) / 1e7
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
            raise FenceRefused(f"fence item {k}: latitude/longitude {lat}, {lon} out of range")
        if command in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION):
            count = item.param1
            if not (math.isfinite(count) and count >= 3 and count == int(count)
                    and k + int(count) <= len(items)):
                raise FenceRefused(f"fence item {k}: a polygon of {count} vertices (need >= 3 "
                                   f"consecutive vertex items)")
            vertices = items[k:k + int(count)]
            if any(int(v.command) != command for v in vertices):
                raise FenceRefused(f"fence items {k}-{k + int(count) - 1}: a polygon's "
                                   f"vertices must be consecutive items of one kind")
            polygon = tuple(_north_east(origin, int(v.x) / 1e7, int(v.y) / 1e7)
                            for v in vertices)
            (inclusion if command == FENCE_POLYGON_INCLUSION else exclusion).append(polygon)
            k += int(count)
            continue
        if command in circles:
            radius = float(item.param1)
            circles[command].append(Circle(_north_east(origin, lat, lon), radius))
        elif command != FENCE_RETURN_POINT:
            raise FenceRefused(f"fence item {k}: command {command} is no fence item")
        k += 1
    try:
        fence = Fence(tuple(inclusion), tuple(exclusion), tuple(circles[FENCE_CIRCLE_INCLUSION]),
                      tuple(circles[FENCE_CIRCLE_EXCLUSION]), margin_m)
    except ValueError as exc:
        raise FenceRefused(str(exc)) from None
    return fence if fence else None


async def download_px4_fence(system: Any, origin: Sequence[float], margin_m: float
                             ) -> Fence | None:
    """The geofence plan stored in the PX4 of ``system`` (a MAVSDK ``System``), as a fence in
    the fleet frame (None: PX4 has none); FenceRefused when it is no fence, MissionRawError
    when every download failed."""
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync, MissionRawError

    plugin = MissionRawAsync(system)
    for attempt in range(1, DOWNLOAD_ATTEMPTS + 1):
        try:
            items = await plugin.download_geofence()
            break
        except MissionRawError as exc:
            if attempt == DOWNLOAD_ATTEMPTS:
                raise
            log.warning("geofence download failed (%s), try %d of %d", exc, attempt,
                        DOWNLOAD_ATTEMPTS)
            await asyncio.sleep(DOWNLOAD_RETRY_S)
    return fence_from_items(list(items), origin, margin_m)


# ---- the fence on the bus (a ``fence`` command) ------------------------------------------------
#: Zone kinds of the flat form: polygons (count vertices, then north, east of each) and circles
#: (count 1, then north, east, radius).
INCLUSION_POLYGON, EXCLUSION_POLYGON, INCLUSION_CIRCLE, EXCLUSION_CIRCLE = 1, 2, 3, 4
#: The flat form is at most this many numbers (64 zones of 1000 vertices would be 128,000; a
#: fence that large is not meant to cross the bus in one command).
MAX_FLAT = 20_000


def fence_to_flat(fence: Fence | None) -> tuple[float, ...]:
    """``fence`` as the flat numbers of :attr:`companion.schema.MissionCommand.fence` (a
    recording's JSON schema may hold no array of arrays): the margin, then each zone as kind,
    count and its numbers. No fence: empty."""
    if fence is None or not fence:
        return ()
    flat: list[float] = [float(fence.margin_m)]
    for kind, polygons in ((INCLUSION_POLYGON, fence.inclusion), (EXCLUSION_POLYGON, fence.exclusion)):
        for polygon in polygons:
            flat += [float(kind), float(len(polygon)), *(float(x) for vertex in polygon for x in vertex)]
    for kind, circles in ((INCLUSION_CIRCLE, fence.inclusion_circles),
                          (EXCLUSION_CIRCLE, fence.exclusion_circles)):
        for c in circles:
            flat += [float(kind), 1.0, float(c.centre_ne_m[0]), float(c.centre_ne_m[1]), float(c.radius_m)]
    return tuple(flat)


def fence_from_flat(flat: Sequence[float]) -> Fence | None:
    """The fence of :func:`fence_to_flat`'s numbers (empty: None, no fence); ValueError naming
    what is wrong (a bad kind or count, numbers missing, or a zone :class:`Fence` refuses)."""
    if not flat:
        return None
    if len(flat) > MAX_FLAT:
        raise ValueError(f"fence: {len(flat)} numbers, more than {MAX_FLAT}")
    if not all(math.isfinite(x) for x in flat):
        raise ValueError("fence: a number is not finite")
    margin, zones, k = float(flat[0]), {1: [], 2: [], 3: [], 4: []}, 1
    while k < len(flat):
        if k + 2 > len(flat):
            raise ValueError(f"fence: zone at {k}: no kind and count")
        kind, count = flat[k], flat[k + 1]
        if kind not in zones or count != int(count) or count < 1:
            raise ValueError(f"fence: zone at {k}: kind {kind:g}, count {count:g} (kinds 1-4)")
        width = 3 if kind >= INCLUSION_CIRCLE else 2 * int(count)
        if kind >= INCLUSION_CIRCLE and count != 1:
            raise ValueError(f"fence: zone at {k}: a circle's count is 1, got {count:g}")
        values = flat[k + 2:k + 2 + width]
        if len(values) != width:
            raise ValueError(f"fence: zone at {k}: {len(values)} numbers of {width}")
        if kind >= INCLUSION_CIRCLE:
            zones[int(kind)].append(Circle((float(values[0]), float(values[1])), float(values[2])))
        else:
            zones[int(kind)].append(tuple((float(values[i]), float(values[i + 1]))
                                          for i in range(0, width, 2)))
        k += 2 + width
    fence = Fence(tuple(zones[1]), tuple(zones[2]), tuple(zones[3]), tuple(zones[4]), margin)
    return fence if fence else None


def fence_summary(fence: Fence | None) -> dict[str, Any]:
    """What an operator reads of a fence (the monitor's line): the inclusion zones (polygon
    vertices, circles), the exclusion zones, the margin."""
    if fence is None or not fence:
        return {"zones": 0, "inclusion_vertices": [], "inclusion_circles": 0, "exclusions": 0,
                "margin_m": None}
    return {"zones": len(fence.inclusion) + len(fence.exclusion) + len(fence.inclusion_circles)
            + len(fence.exclusion_circles),
            "inclusion_vertices": [len(p) for p in fence.inclusion],
            "inclusion_circles": len(fence.inclusion_circles),
            "exclusions": len(fence.exclusion) + len(fence.exclusion_circles),
            "margin_m": fence.margin_m}


class _FenceFile(_Strict):
    fence: FenceSpec


def load_fence_file(path: str | Path) -> Fence | None:
    """A fence file for ``companion mission fence FILE``: a ``[fence]`` table with the fleet
    file's keys (an empty table: no fence). FenceRefused naming the key."""
    try:
        spec = msgspec.toml.decode(Path(path).read_bytes(), type=_FenceFile).fence
    except OSError as exc:
        raise FenceRefused(f"{path}: cannot read it ({exc.strerror})") from exc
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise FenceRefused(f"{path}: {exc} (a fence file is a [fence] table with the keys of "
                           f"a fleet file's, docs/geofence.md)") from exc
    if spec.from_px4:
        raise FenceRefused(f"{path}: from_px4 is a fleet file's key; a fence file gives the "
                           f"zones - at `$.fence.from_px4`")
    problems = spec.problems()
    if problems:
        raise FenceRefused(f"{path}: " + "; ".join(problems))
    return spec.to_fence()
