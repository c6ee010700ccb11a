"""The formation leader's PX4 mission as the formation's route (``[mission] source = "px4"``).

A ground station (QGroundControl, MAVProxy, a MAVSDK script) uploads a mission to the leader's
PX4 as to any PX4. The leader's companion reads it with MAVSDK's ``mission_raw`` (a download
when it becomes the leader, and again on every ``mission_changed``: MAVSDK 4 raises that when
MISSION_CURRENT's ``mission_id`` changes, which PX4 sends on every link, so an upload on the
ground station's link is seen on the companion's), turns it into a route (:func:`mission_route`,
pure) and publishes it as the ``route`` :class:`~companion.schema.MissionCommand` that
``companion mission route`` sends, through the same :class:`~companion.commands.Commander`. So
every member accepts or refuses it by the same rules, answers it, and switches on the same tick.

Who publishes, and with which credential: only the ``mission`` role may put
``fleet/<f>/command`` (the access control, :mod:`companion.security`); a companion's own
``vehicle-<id>`` certificate cannot. The leader joins the bus a second time as the fleet
file's ``[operator]`` (the mission role's certificate, as ``companion mission`` does), only
when it has a mission to publish. Opting in therefore puts the mission credential on every
member that may lead; the ACL itself is unchanged (docs/operations.md says what that costs).

The leader: the lowest vehicle id among the formation's live members (its own, and every member
whose state arrived within ``staleness_s``): every member computes it from what it hears, with
no election. When the leader is lost, the next lowest becomes leader and reads its own PX4's
mission: an empty one (the usual case: the ground station uploaded to the old leader) changes
nothing, so the route already published stays and the formation flies on; a mission equal to
the route in force is not published again (that would restart it from its first waypoint).

A first NAV_TAKEOFF (a ground station starts every plan with one) is passed over: the
formation is in the air already. What is refused, as a whole mission (a STATUSTEXT to the
ground station, a log line, nothing published, nothing changes in flight): any other item but
NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND and NAV_RETURN_TO_LAUNCH (a DO_JUMP, a later takeoff,
...); a land or return before the last item; more than :data:`MAX_ITEMS` items; a number
that is not finite; a frame other than global (AMSL) or global-relative; a waypoint farther
than :data:`MAX_RANGE_M` from the fleet origin; a slot target on or under the ground, beyond
the altitude limits or outside the fence in force (:func:`route_problems`, the check every
member runs again on the command).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

from .logs import event
from .routes import Route, _north_east, route_problems, waypoint_row
from .scenario import WaypointSpec
from .schema import WaypointRow

__all__ = ["MAX_ITEMS", "MAX_RANGE_M", "MissionRoute", "Px4MissionWatcher", "RawItem",
           "close_commander", "leader_of", "mission_route", "open_commander"]

log = logging.getLogger("companion.px4mission")

#: MAV_CMD values taken (common.xml).
NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF = 16, 19, 20, 21, 22
_NAMES = {16: "NAV_WAYPOINT", 19: "NAV_LOITER_TIME", 20: "NAV_RETURN_TO_LAUNCH", 21: "NAV_LAND",
          22: "NAV_TAKEOFF", 17: "NAV_LOITER_UNLIM", 18: "NAV_LOITER_TURNS", 177: "DO_JUMP",
          178: "DO_CHANGE_SPEED", 201: "DO_SET_ROI", 189: "DO_LAND_START", 206: "DO_SET_CAM_TRIGG_DIST",
          82: "NAV_SPLINE_WAYPOINT", 31: "NAV_LOITER_TO_ALT", 84: "NAV_VTOL_TAKEOFF", 85: "NAV_VTOL_LAND"}
#: MAV_FRAME: altitude above mean sea level, or above the vehicle's home (x, y: degE7 in a
#: MISSION_ITEM_INT, which is what MAVSDK's mission_raw gives).
_AMSL_FRAMES, _RELATIVE_FRAMES = {0, 5}, {3, 6}
#: At most this many items. Why 500: every item is one request and one answer on the
#: vehicle's link, so a 500-item mission takes 10-25 s to download over a telemetry radio
#: (20-50 ms a round trip), the longest a retask should wait; and the route crosses the bus
#: as one command of 6 numbers a waypoint (~27 kB for 500) that every member checks for every
#: slot. PX4 itself stores 10,000; the fleet file's routes allow 1000 waypoints.
MAX_ITEMS = 500
#: A waypoint farther than this from the fleet origin is refused: the fleet frame's projection
#: (equirectangular around the origin, :class:`companion.link.FrameMap`) is meant for the few
#: kilometres of a formation flight, and a mistyped coordinate is usually far off.
MAX_RANGE_M = 20_000.0
#: A download that fails (busy, lost) is retried this often, this long apart at first.
DOWNLOAD_ATTEMPTS, DOWNLOAD_RETRY_S = 4, 0.5
#: How often the watcher looks whether it is the leader and whether a follow-up is due.
LOOK_EVERY_S = 0.25
#: What the formation does after the route's last waypoint: what routes do (``[mission]
#: on_arrival``), land (a NAV_LAND), or the formation's ``return`` (a NAV_RETURN_TO_LAUNCH).
Then = Literal["arrive", "land", "return"]
#: STATUSTEXT (common.xml): severity and text length.
MAV_SEVERITY_WARNING, MAV_SEVERITY_INFO, STATUSTEXT_LEN = 4, 6, 50


class RawItem(NamedTuple):
    """One mission item as MAVSDK's ``mission_raw`` gives it (MISSION_ITEM_INT's fields)."""

    seq: int
    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def of(cls, item: Any) -> RawItem:
        """From a ``mavsdk.plugins.mission_raw.MissionItem`` (or anything with its fields)."""
        return cls(int(item.seq), int(item.frame), int(item.command), float(item.param1),
                   float(item.param2), float(item.param3), float(item.param4), int(item.x),
                   int(item.y), float(item.z))


@dataclass(frozen=True)
class MissionRoute:
    """An accepted mission: the route's waypoints and what comes after the last one."""

    waypoints: tuple[WaypointSpec, ...]
    then: Then

    def rows(self) -> list[WaypointRow]:
        return [waypoint_row(w) for w in self.waypoints]


class Refused(ValueError):
    """A mission that is not flown; the message says which item and why (short enough to
    start a STATUSTEXT)."""


def _name(command: int) -> str:
    return _NAMES.get(command, f"command {command}")


def mission_route(items: Sequence[RawItem], origin: Sequence[float], home_amsl_m: float | None,
                  slots: Mapping[int, Sequence[float]], floor_m: float | None = None,
                  ceiling_m: float | None = None, fence: Any = None) -> MissionRoute | None:
    """The route of a downloaded mission in the fleet frame (local NED around ``origin``, the
    fleet file's ``[fleet] origin``; relative altitudes above ``home_amsl_m``, the vehicle's
    home), checked for every member's slot in ``slots`` against the altitude limits and the
    ``fence`` in force (a :class:`companion.avoidance.Fence`, or None). None: an empty mission
    (nothing to fly, nothing to refuse). :class:`Refused` with the reason for anything it will
    not fly."""
    if not items:
        return None
    if len(items) > MAX_ITEMS:
        raise Refused(f"{len(items)} items, more than {MAX_ITEMS}: mission refused")
    waypoints: list[WaypointSpec] = []
    then: Then = "arrive"
    for k, item in enumerate(items):
        where = f"item {k}"
        if k == 0 and item.command == NAV_TAKEOFF:
            continue  # a ground station's first item: the formation is in the air already
        if item.command not in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND, NAV_RETURN_TO_LAUNCH):
            raise Refused(f"{where}: {_name(item.command)} is not flown: mission refused")
        if then != "arrive":
            raise Refused(f"{where}: after the {then} at item {k - 1}: mission refused")
        if item.command == NAV_RETURN_TO_LAUNCH:
            then = "return"
            continue
        if item.command == NAV_LAND and item.x == 0 and item.y == 0:
            then = "land"  # land where the formation is (MAVLink: 0, 0 is "here")
            continue
        if item.command == NAV_LAND:  # its altitude is the ground's: never flown to
            point = _point(item._replace(z=0.0), where, origin, home_amsl_m)
            if not waypoints:
                raise Refused(f"{where}: a NAV_LAND with a position needs a waypoint before it "
                              f"(its altitude): mission refused")
            point = (point[0], point[1], waypoints[-1].ned_m[2])
            waypoints.append(WaypointSpec(point))
            then = "land"
            continue
        point = _point(item, where, origin, home_amsl_m)
        hold, radius = item.param1, item.param2
        if not (math.isfinite(hold) and 0.0 <= hold <= 3600.0):
            raise Refused(f"{where}: hold {hold} s is not in 0-3600: mission refused")
        accept = radius if item.command == NAV_WAYPOINT and math.isfinite(radius) \
            and 0.0 < radius <= 1000.0 else None
        waypoints.append(WaypointSpec(point, hold_s=hold, acceptance_radius_m=accept))
    if not waypoints and then == "arrive":
        return None
    if waypoints:
        route = Route(tuple(sorted(slots)), tuple(waypoints),
                      {v: tuple(map(float, s)) for v, s in slots.items()})  # type: ignore[misc]
        problems = route_problems(route, floor_m, ceiling_m, fence=fence)
        if problems:
            raise Refused(f"{problems[0]}: mission refused" + (
                f" ({len(problems) - 1} more problems)" if len(problems) > 1 else ""))
    return MissionRoute(tuple(waypoints), then)


def _point(item: RawItem, where: str, origin: Sequence[float],
           home_amsl_m: float | None) -> tuple[float, float, float]:
    if item.frame not in _AMSL_FRAMES | _RELATIVE_FRAMES:
        raise Refused(f"{where}: frame {item.frame} is not global (0, 5) or global-relative "
                      f"(3, 6): mission refused")
    lat, lon, alt = item.x * 1e-7, item.y * 1e-7, item.z
    if not (math.isfinite(alt) and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise Refused(f"{where}: position {lat}, {lon}, {alt} is not a finite latitude, "
                      f"longitude and altitude: mission refused")
    if item.frame in _RELATIVE_FRAMES:
        if home_amsl_m is None or not math.isfinite(home_amsl_m):
            raise Refused(f"{where}: altitude above home, and the vehicle has no home "
                          f"position: mission refused")
        alt = home_amsl_m + alt
    n, e = _north_east(origin, lat, lon)
    if math.hypot(n, e) > MAX_RANGE_M:
        raise Refused(f"{where}: {math.hypot(n, e) / 1000:.1f} km from the fleet origin, more "
                      f"than {MAX_RANGE_M / 1000:g} km: mission refused")
    return n, e, float(origin[2]) - alt


def leader_of(members: Sequence[int], me: int, live: set[int]) -> int:
    """The formation's leader as ``me`` sees it: the lowest id among itself and the members it
    hears (``live``). Every member hearing the same computes the same."""
    return min({me} | (set(members) & live))


def follow_up_due(then: Then, seq: int, states: Mapping[int, Any]) -> bool | None:
    """Whether the land or return after a mission's route is due: the state of every live
    member (``states``) says it arrived at the end of that route (``route_id`` ``seq``; an
    older route id: not switched yet). None: never (a later command replaced the route, or a
    member is already landing or stopped)."""
    if then == "arrive" or not states:
        return None
    if any(s.route_id > seq or s.status in ("landing", "stopped", "aborted")
           for s in states.values()):
        return None
    return all(s.route_id == seq and s.status == "arrived" for s in states.values())


# ---- the watcher (the daemon's side) ---------------------------------------------------------
class Px4MissionWatcher:
    """Reads the leader's PX4 mission and publishes it as the formation's route (see the module
    doc). ``daemon``: the :class:`companion.daemon.Daemon` whose link, config, view and route
    are read; it never writes them (the route changes only through the command, as for every
    member)."""

    def __init__(self, daemon: Any) -> None:
        self.daemon = daemon
        self.cfg = daemon.cfg
        self.leading = False
        self._changed = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._mission: Any = None
        self._commander: Any = None
        self._follow_up: tuple[int, Then] | None = None
        #: Counts for the summary line at the end.
        self.published = self.refused = 0

    # ---- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        self._task = asyncio.create_task(self._main())
        event(log, "px4_mission_watch", vehicle=self.cfg.vehicle_id,
              why="[mission] source = \"px4\": the formation's leader flies its PX4's mission "
                  "as the route")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        if self._commander is not None:
            commander, self._commander = self._commander, None
            await asyncio.to_thread(close_commander, commander)
        event(log, "px4_mission_summary", published=self.published, refused=self.refused)

    # ---- what the daemon knows -----------------------------------------------------------
    def _live_states(self) -> dict[int, Any]:
        """The newest state of each live member (own included): one that arrived within
        ``staleness_s``, as the formation's snapshots count a member."""
        view, cfg = self.daemon.view, self.cfg
        now, fresh_s = self.daemon._now(), cfg.control.staleness_s  # noqa: SLF001
        found = {}
        for v in cfg.members:
            history = view.vehicles.get((cfg.fleet.name, v))
            if history is not None and history.items and \
                    now - history.items[-1].t_meas_s <= fresh_s:
                found[v] = history.items[-1]
        return found

    # ---- the loop ------------------------------------------------------------------------
    async def _main(self) -> None:
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

        system = await self.daemon.link.sdk.first_autopilot(timeout_s=0)
        if system is None:
            event(log, "px4_mission_unavailable", logging.ERROR,
                  why="the vehicle link has no autopilot system to read the mission of")
            return
        self._mission = MissionRawAsync(system)
        changes = asyncio.create_task(self._watch_changes())
        try:
            await self._run()
        finally:
            changes.cancel()
            await asyncio.gather(changes, return_exceptions=True)

    async def _watch_changes(self) -> None:
        async for _ in self._mission.subscribe_mission_changed():
            self._changed.set()

    async def _run(self) -> None:
        cfg = self.cfg
        # Every live member is heard within staleness_s: no member takes the lead before it
        # could have heard a lower id.
        await asyncio.sleep(cfg.control.staleness_s)
        while True:
            try:
                await asyncio.wait_for(self._changed.wait(), LOOK_EVERY_S)
            except TimeoutError:
                pass
            live = sorted(self._live_states())
            leading = leader_of(cfg.members, cfg.vehicle_id, set(live)) == cfg.vehicle_id
            if leading != self.leading:
                self.leading = leading
                event(log, "px4_mission_leader" if leading else "px4_mission_not_leader",
                      vehicle=cfg.vehicle_id, live=live,
                      why="the lowest id among the formation's live members: this vehicle reads "
                          "its PX4's mission" if leading else "a live member has a lower id")
                if leading:
                    self._changed.set()
            if not leading:
                self._changed.clear()
                continue
            if self._changed.is_set():
                self._changed.clear()
                await self._take_mission()
            await self._maybe_follow_up()

    async def _download(self) -> list[RawItem]:
        from mavsdk.asyncio.plugins.mission_raw import MissionRawError

        delay = DOWNLOAD_RETRY_S
        for attempt in range(1, DOWNLOAD_ATTEMPTS):
            try:
                return [RawItem.of(i) for i in await self._mission.download_mission()]
            except MissionRawError as exc:
                event(log, "px4_mission_download_retry", logging.WARNING, attempt=attempt,
                      why=str(exc), retry_in_s=delay)
                await asyncio.sleep(delay)
                delay *= 2.0
        return [RawItem.of(i) for i in await self._mission.download_mission()]

    async def _take_mission(self) -> None:
        cfg, daemon = self.cfg, self.daemon
        try:
            items = await self._download()
        except Exception as exc:  # noqa: BLE001  (MAVSDK's errors): said; the next change retries
            event(log, "px4_mission_download_failed", logging.WARNING,
                  why=f"{type(exc).__name__}: {exc}"[:200], next="the next mission_changed")
            return
        home = await self._home_amsl_m()
        in_force = daemon.route.route
        try:
            mission = mission_route(items, cfg.fleet.origin, home, in_force.slots,
                                    cfg.limits.min_altitude_m, cfg.limits.max_altitude_m,
                                    getattr(daemon.route, "fence", None))
        except Refused as exc:
            self.refused += 1
            event(log, "px4_mission_refused", logging.WARNING, items=len(items), why=str(exc),
                  next="nothing changes in flight; upload a corrected mission")
            await self._tell_gcs(MAV_SEVERITY_WARNING, f"Mission refused: {exc}")
            return
        if mission is None:
            event(log, "px4_mission_empty", items=len(items),
                  why="no waypoint to fly: the route in force stays")
            return
        if mission.waypoints and [waypoint_row(w) for w in in_force.waypoints] == mission.rows():
            event(log, "px4_mission_already_flown", route_id=in_force.route_id,
                  why="the route in force is this mission's: publishing it again would restart "
                      "it from its first waypoint")
            return
        if not mission.waypoints:  # a land or a return alone
            await self._send(mission.then, [])
            return
        command, answers = await self._send("route", mission.rows())
        self._follow_up = None
        if command is not None and answers and all(a.accepted for a in answers):
            if mission.then != "arrive":
                self._follow_up = (command.seq, mission.then)
            await self._tell_gcs(MAV_SEVERITY_INFO, f"Mission: {len(mission.waypoints)} wp, "
                                                    f"then {mission.then}")
        elif command is not None:
            refused = [a.line() for a in answers if not a.accepted]
            await self._tell_gcs(MAV_SEVERITY_WARNING, f"Mission refused: {refused[0]}"
                                 if refused else "Mission: no member answered")

    async def _maybe_follow_up(self) -> None:
        if self._follow_up is None:
            return
        seq, then = self._follow_up
        due = follow_up_due(then, seq, self._live_states())
        if due is None:
            self._follow_up = None
        elif due:
            self._follow_up = None
            await self._send(then, [])

    async def _send(self, action: str, rows: list[WaypointRow]) -> tuple[Any, list[Any]]:
        """One command for this formation through the mission role's commander, and every
        member's answer (logged)."""
        try:
            if self._commander is None:
                self._commander = await asyncio.to_thread(open_commander, self.cfg)
            command, answers = await asyncio.to_thread(
                _send_and_wait, self._commander, action, self.cfg.formation, rows)
        except Exception as exc:  # noqa: BLE001  (Zenoh's errors): said, nothing sent
            event(log, "px4_mission_not_published", logging.ERROR, action=action,
                  why=f"{type(exc).__name__}: {exc}"[:300])
            return None, []
        self.published += 1
        event(log, "px4_mission_published", seq=command.seq, action=action,
              waypoints=len(rows), accepted=[a.vehicle for a in answers if a.accepted],
              answers=[a.line() for a in answers],
              why="the leader's PX4 mission, sent as the formation's command")
        return command, answers

    async def _home_amsl_m(self) -> float | None:
        try:
            home = await asyncio.wait_for(self.daemon.link.telemetry.home(), 2.0)
        except Exception:  # noqa: BLE001  no home yet: relative altitudes are refused
            return None
        alt = float(home.absolute_altitude_m)
        return alt if math.isfinite(alt) else None

    async def _tell_gcs(self, severity: int, text: str) -> None:
        """A STATUSTEXT to the ground station through MAVSDK's ``mavlink_direct`` (PX4
        forwards it from the companion's link), as :mod:`companion.gcsreport` does."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        fields = {"severity": severity, "text": text[:STATUSTEXT_LEN], "id": 0, "chunk_seq": 0}
        try:
            await self.daemon.link.direct.send_message(
                MavlinkMessage("STATUSTEXT", 0, 0, 0, 0, json.dumps(fields)))
            event(log, "gcs_told", text=fields["text"])
        except Exception as exc:  # noqa: BLE001  telling never stops the flight
            event(log, "gcs_send_failed", logging.WARNING, message="STATUSTEXT",
                  why=f"{type(exc).__name__}: {exc}"[:200])


#: The leader's commands act this long after they are sent, and their answers are awaited this
#: long (the CLI's: 0.5 s and 1 s): the companion shares its host with its control loop.
LEAD_S, ANSWER_S = 1.0, 2.0


def open_commander(cfg: Any) -> Any:
    """The mission role's commander on the fleet's bus (``[operator]``'s credentials)."""
    import zenoh

    from .bus import zenoh_config
    from .commands import Commander
    from .keys import Keys

    if cfg.operator_zenoh is None:
        raise RuntimeError("no [operator] bus settings in the config")
    session = zenoh.open(zenoh_config(cfg.operator_zenoh, None, cfg.fleet.name,
                                      sorted(cfg.fleet_formations), cfg.fleet.admit))
    return Commander(session, Keys(cfg.fleet.name), cfg.fleet_formations)


def _send_and_wait(commander: Any, action: str, formation: str, rows: list[WaypointRow]
                   ) -> tuple[Any, list[Any]]:
    """``companion mission``'s path: wait to hear the members, send, collect the answers."""
    from .mission_cli import send_command

    return send_command(commander, action, [formation], lead_s=LEAD_S,  # type: ignore[arg-type]
                        timeout_s=ANSWER_S, waypoints=rows)


def close_commander(commander: Any) -> None:
    commander.close()
    commander.session.close()
