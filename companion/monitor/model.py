"""The fleet (or the whole airspace) as the monitor sees it: bus samples in, one JSON-able
snapshot out.

Pure bookkeeping, no Zenoh and no clock of its own: every input carries its receive time and
:meth:`FleetModel.snapshot` is asked "as of now", so tests drive it deterministically and the
table, the page and ``--json`` all show the same numbers. Ages are receive-time ages (a replay
of old samples is as fresh as it is received); geometry compares measurement times only.

Each formation's mission (:meth:`FleetModel.snapshot` ``formations``): the waypoint its
members fly to as "i of n", the ETA to it, and the last operator command with every member's
answer. What the bus does not say is None (shown as "—"), never guessed:

- *i* is the waypoint index the members publish (``VehicleState.waypoint``, 1-based here);
  most members' (route id, index) counts, and ``agree`` says whether all said the same.
- *n* is the length of the route in force, named by the states' ``route_id``: 0 is the fleet
  file's route (known only when the monitor is given it, ``--config``); any other id is the
  sequence number of the command that set it: a ``route`` command's waypoints, 1 for ``goto``
  and ``return``, and for ``shape`` the waypoints the previous route had left (its n minus the
  index a member published last under it: the daemon keeps the rest of the route). A command
  the monitor never heard (it started later) leaves n unknown.
- *ETA* = distance / closing speed, from the members' own states: the distance from the mean
  of the members' positions to the mean of their targets (each member's target is the
  waypoint plus its slot, so this is the reference point's distance to the waypoint), over
  the mean velocity's component toward it. Only members heard fresh on the majority's route
  key count; none while a member holds, is before the go or lands (their targets are not the
  waypoint then), or while the formation closes slower than :data:`MIN_CLOSING_MPS`.
- *last command*: the newest command (by sequence number) that names the formation, names
  none (every formation), or that a member answered (a command for an unknown formation is
  answered by everyone); each member's answer, or None when none was heard. Its age is the
  receive-time age of the command (of its first answer when the command itself was missed).

Each formation's fence (``formations[].fence``) and each vehicle's distance to its edge
(``vehicles[].fence``): the fence a vehicle flies is the newest ``fence`` command it accepted
(heard with its answer), else the fleet file's ``[fence]`` (known only with ``--config``;
with ``from_px4`` the PX4 plan a companion took at setup is not on the bus, so the fleet
file's is shown marked so), else unknown (None). A formation whose members fly different
fences (one refused a fence command) is shown with ``agree`` false and every member's source.
The distance is the signed horizontal clearance to the nearest edge of the allowed area
(:meth:`companion.avoidance.Fence.clearance_m`: positive inside, negative outside, an alarm),
from the member's last state.

Why alarms are judged here and not by the views: "alarming" must mean the same thing in the
terminal, the browser and a script reading ``--json``.

Watching the airspace (no fleet given), vehicles and obstacles are kept by ``(fleet, id)``:
ids of different fleets may clash, they are different vehicles (as the companions see them). A
fleet is ``lost`` once every vehicle of it is gone (all its tokens vanished); it stays listed,
as gone vehicles do, so an operator sees what left instead of a shorter list.
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict, deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.avoidance import Fence
from companion.geofence import fence_from_flat, fence_summary
from companion.keys import parse_any
from companion.plausibility import Plausibility
from companion.schema import (
    BadPayload,
    CommandAck,
    DecisionMsg,
    MissionCommand,
    MissionGo,
    ObstacleTrack,
    Payload,
    VehicleState,
    decode,
)
from companion.vehicleclock import DEFAULT_MAX_OFFSET_S

#: Receive times kept per vehicle for its message rate.
RATE_WINDOW_S = 2.0
#: Trail points: at most one per TRAIL_EVERY_S, TRAIL_POINTS kept (a minute).
TRAIL_EVERY_S = 0.5
TRAIL_POINTS = 120
#: Neighbours/obstacles are moved to the vehicle's measurement time by their velocity, for at
#: most this long (beyond it a constant-velocity guess is worse than the last position).
MAX_EXTRAPOLATION_S = 1.0
#: Distinct keys with errors kept apart; more are pooled (a flood of random keys stays bounded).
MAX_ERROR_KEYS = 100
OTHER_KEYS = "(other keys)"
#: Commands (with their answers) kept per fleet: the last command shown, and the routes the
#: states' route ids name. Older ones are dropped (a flood of sequence numbers stays bounded).
MAX_COMMANDS = 64
#: Answers kept per command (a fleet's vehicle ids are 0..254).
MAX_ANSWERS = 255
#: Below this speed toward the waypoint (m/s) the formation is not closing: no ETA.
MIN_CLOSING_MPS = 0.2
#: Closer than this (m), the formation is at its waypoint: ETA 0.
AT_WAYPOINT_M = 0.05
#: Phases whose published target is the route's waypoint plus the member's slot.
_ON_ROUTE = frozenset({"flying", "arrived"})


@dataclass
class VehicleEntry:
    fleet: str
    id: int
    state: VehicleState | None = None
    decision: DecisionMsg | None = None
    last_recv_s: float = -math.inf
    #: None: no liveliness token seen yet; False: its token vanished (the process left).
    alive: bool | None = None
    messages: int = 0
    recv_s: deque[float] = field(default_factory=deque)
    trail: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=TRAIL_POINTS))
    trail_t_s: float = -math.inf


@dataclass
class ObstacleEntry:
    fleet: str
    track: ObstacleTrack
    recv_s: float


@dataclass
class CommandEntry:
    """One command of a fleet as heard: the command (None: only its answers were heard), when
    it (or its first answer) was received, and every vehicle's answer."""

    seq: int
    command: MissionCommand | None
    recv_s: float
    answers: dict[int, CommandAck] = field(default_factory=dict)

    @property
    def action(self) -> str:
        if self.command is not None:
            return self.command.action
        return next(iter(self.answers.values())).action


def _reason(exc: BadPayload) -> str:
    """A short, low-cardinality reason (the full text stays in ``last_error``)."""
    text = str(exc)
    if text.startswith("schema version"):
        return "other schema version"
    if text.startswith("non-finite"):
        return "non-finite number"
    return "undecodable"


_EXPECTED: dict[str, type[Payload]] = {"state": VehicleState, "decision": DecisionMsg,
                                       "obstacle": ObstacleTrack, "mission": MissionGo,
                                       "command": MissionCommand, "ack": CommandAck}


class FleetModel:
    """Latest state of every vehicle and obstacle of one fleet (``fleet`` None: of every fleet
    heard), and the errors seen."""

    def __init__(self, fleet: str | None, d_safe_m: float = 1.0, stale_after_s: float = 1.5,
                 forget_s: float = 10.0, plausibility: Plausibility | None = None,
                 planned_waypoints: Mapping[str, int] | None = None,
                 fleet_formations: Mapping[int, str] | None = None,
                 fleet_fence: tuple[Fence | None, bool] | None = None) -> None:
        self.fleet = fleet
        #: From the fleet file (``--config``), for ``fleet`` only: the number of waypoints of
        #: each formation's own route (route id 0), and every vehicle's formation (members
        #: never heard are listed as not answering).
        self.planned_waypoints = dict(planned_waypoints or {})
        self.fleet_formations = dict(fleet_formations or {})
        #: The fleet file's ``[fence]`` and its ``from_px4`` (None: no fleet file given).
        self.fleet_fence = fleet_fence
        #: Fences of the ``fence`` commands heard, decoded once, by (fleet, seq); None: the
        #: command's zones are no fence (every member refuses it).
        self._fences: dict[tuple[str, int], Fence | None | ValueError] = {}
        #: Teleporting states/tracks are counted as errors ("implausible"), not shown as truth.
        self.plausibility = plausibility
        self.d_safe_m, self.stale_after_s, self.forget_s = d_safe_m, stale_after_s, forget_s
        self.vehicles: dict[tuple[str, int], VehicleEntry] = {}
        self.obstacles: dict[tuple[str, str], ObstacleEntry] = {}
        #: Each fleet's mission go (wall clock of scenario t = 0).
        self.t0_s: dict[str, float] = {}
        #: Each fleet's last operator command, and each vehicle's last answer.
        self.last_command: dict[str, MissionCommand] = {}
        self.acks: dict[tuple[str, int], CommandAck] = {}
        #: Each fleet's last MAX_COMMANDS commands by sequence number, with their answers.
        self.commands: dict[str, OrderedDict[int, CommandEntry]] = {}
        #: Waypoints of the routes ``shape`` commands set, by (fleet, route id): learned when
        #: a member's state switches to it (n minus the index it left the old route at).
        self.route_lengths: dict[tuple[str, int], int] = {}
        self.messages = 0
        self.errors: Counter[tuple[str, str]] = Counter()
        self.last_error: str | None = None

    # ---- input ---------------------------------------------------------------------------
    def error(self, key: str, reason: str, detail: str = "") -> None:
        keys = {k for k, _ in self.errors}
        if key not in keys and len(keys) >= MAX_ERROR_KEYS:
            key = OTHER_KEYS
        self.errors[(key, reason)] += 1
        self.last_error = f"{key}: {detail or reason}"[:200]

    def _watched(self, key: str) -> tuple[str, str, str] | None:
        """``(fleet, kind, id)`` of a key of a watched fleet, else None."""
        where = parse_any(key)
        return where if where is not None and self.fleet in (None, where[0]) else None

    def on_sample(self, key: str, data: bytes, recv_s: float) -> None:
        """One raw sample from ``fleet/<fleet>/**`` (or ``fleet/**``); anything wrong is
        counted, never raised."""
        self.messages += 1
        where = self._watched(key)
        if where is None or where[1] not in _EXPECTED:  # liveliness tokens are no samples
            self.error(key, "unknown key")
            return
        try:
            payload = decode(data)
        except BadPayload as exc:
            self.error(key, _reason(exc), str(exc))
            return
        fleet, kind, ident = where
        if not isinstance(payload, _EXPECTED[kind]):
            self.error(key, "wrong payload for key", type(payload).__name__)
            return
        if self.plausibility is not None and isinstance(payload, (VehicleState, ObstacleTrack)) \
                and str(payload.id) == ident and (why := self.plausibility.check(payload, fleet)):
            self.error(key, "implausible", why)
            return
        if isinstance(payload, MissionGo):
            self.t0_s[fleet] = payload.t0_s
        elif isinstance(payload, MissionCommand):
            self.last_command[fleet] = payload
            entry = self._command_entry(fleet, payload.seq, recv_s)
            if entry is not None and entry.command is None:
                entry.command = payload
                entry.recv_s = recv_s
        elif isinstance(payload, CommandAck):
            if str(payload.id) != ident:
                self.error(key, "id does not match key", str(payload.id))
                return
            self.acks[(fleet, payload.id)] = payload
            entry = self._command_entry(fleet, payload.seq, recv_s)
            if entry is not None and (payload.id in entry.answers
                                      or len(entry.answers) < MAX_ANSWERS):
                entry.answers.setdefault(payload.id, payload)  # the first answer counts
        elif isinstance(payload, ObstacleTrack):
            if payload.id != ident:
                self.error(key, "id does not match key", payload.id)
                return
            self.obstacles[(fleet, ident)] = ObstacleEntry(fleet, payload, recv_s)
        else:
            if str(payload.id) != ident:
                self.error(key, "id does not match key", str(payload.id))
                return
            self._on_vehicle(fleet, payload, recv_s)

    def _command_entry(self, fleet: str, seq: int, recv_s: float) -> CommandEntry | None:
        """The entry of command ``seq`` (made when first heard of); None for one older than
        every command kept once MAX_COMMANDS are (it would be dropped at once)."""
        book = self.commands.setdefault(fleet, OrderedDict())
        entry = book.get(seq)
        if entry is not None:
            return entry
        if len(book) >= MAX_COMMANDS and seq < min(book):
            return None
        entry = book[seq] = CommandEntry(seq, None, recv_s)
        if len(book) > MAX_COMMANDS:
            del book[min(book)]
        return entry

    def _on_route_switch(self, fleet: str, old: VehicleState, new: VehicleState) -> None:
        """A member's state names another route than its last one: a ``shape`` command's route
        is the old route's remaining waypoints (:meth:`companion.routes.FormationRoute.route_for`),
        so its length is learned here, once."""
        key = (fleet, new.route_id)
        entry = self.commands.get(fleet, {}).get(new.route_id)
        if key in self.route_lengths or entry is None or entry.command is None \
                or entry.command.action != "shape":
            return
        before = self.route_length(fleet, old.formation, old.route_id)
        if before is not None and before > old.waypoint:
            self.route_lengths[key] = before - old.waypoint

    def route_length(self, fleet: str, formation: str, route_id: int) -> int | None:
        """Waypoints of route ``route_id`` of ``formation`` (None: not knowable here)."""
        if route_id == 0:
            return self.planned_waypoints.get(formation) if fleet == self.fleet else None
        if (fleet, route_id) in self.route_lengths:
            return self.route_lengths[(fleet, route_id)]
        entry = self.commands.get(fleet, {}).get(route_id)
        command = entry.command if entry is not None else None
        if command is None:
            return None
        if command.action in ("goto", "return"):
            return 1
        if command.action == "route" and command.waypoints and len(command.waypoints) % 6 == 0:
            return len(command.waypoints) // 6
        return None

    def _on_vehicle(self, fleet: str, payload: VehicleState | DecisionMsg, recv_s: float) -> None:
        entry = self.vehicles.setdefault((fleet, payload.id), VehicleEntry(fleet, payload.id))
        entry.messages += 1
        entry.last_recv_s = max(entry.last_recv_s, recv_s)
        entry.recv_s.append(recv_s)
        while entry.recv_s and entry.recv_s[0] < recv_s - RATE_WINDOW_S:
            entry.recv_s.popleft()
        if isinstance(payload, DecisionMsg):
            entry.decision = payload
            return
        old = entry.state
        if old is not None and old.route_id != payload.route_id:
            self._on_route_switch(fleet, old, payload)
        entry.state = payload
        if payload.t_meas_s >= entry.trail_t_s + TRAIL_EVERY_S:
            entry.trail.append(payload.position_ned_m)
            entry.trail_t_s = payload.t_meas_s

    def on_token(self, key: str, alive: bool) -> None:
        """A liveliness token ``fleet/<fleet>/alive/<vehicle>`` appeared or vanished."""
        where = self._watched(key)
        if where is None or where[1] != "alive":
            self.error(key, "unknown key")
            return
        fleet, _, vehicle = where
        try:
            vid = int(vehicle)
        except ValueError:
            self.error(key, "bad vehicle id")
            return
        self.vehicles.setdefault((fleet, vid), VehicleEntry(fleet, vid)).alive = alive

    # ---- output --------------------------------------------------------------------------
    def health(self, entry: VehicleEntry, now_s: float) -> str:
        """``gone`` (token vanished, or silent past forget_s without one), ``stale``,
        ``no token`` (data without presence), ``waiting`` (token, no data yet) or ``ok``."""
        age_s = now_s - entry.last_recv_s
        if entry.alive is False or (entry.alive is None and age_s > self.forget_s):
            return "gone"
        if entry.state is None and entry.decision is None:
            return "waiting"
        if age_s > self.stale_after_s:
            return "stale"
        return "no token" if entry.alive is None else "ok"

    def obstacle_health(self, entry: ObstacleEntry, now_s: float) -> str:
        """``live``, ``stale`` (its track silent for stale_after_s) or ``ended`` (silent past
        forget_s: the tracker dropped it or the flight is over; no longer a nearest obstacle)."""
        age_s = now_s - entry.recv_s
        if age_s > self.forget_s:
            return "ended"
        return "stale" if age_s > self.stale_after_s else "live"

    def snapshot(self, now_s: float, trails: bool = False) -> dict[str, Any]:
        """Everything a view shows, as JSON-able builtins (the ``--json`` document)."""
        clearances = self._fence_clearances()
        vehicles = [self._vehicle_row(self.vehicles[key], now_s, trails, clearances.get(key))
                    for key in sorted(self.vehicles)]
        by_key: dict[str, dict[str, int]] = {}
        for (key, reason), count in sorted(self.errors.items()):
            by_key.setdefault(key, {})[reason] = count
        fleets = self._fleets(vehicles)
        return {
            "fleet": self.fleet,
            "time_s": now_s,
            "mission": next((f["mission"] for f in fleets if f["name"] == self.fleet), None),
            "fleets": fleets,
            "formations": self._formations(now_s),
            "limits": {"d_safe_m": self.d_safe_m, "stale_after_s": self.stale_after_s},
            "vehicles": vehicles,
            "obstacles": [{"fleet": fleet, "id": oid, "centre_ned_m": _rv(o.track.centre_ned_m),
                           "velocity_ned_mps": _rv(o.track.velocity_ned_mps),
                           "radius_m": o.track.radius_m, "age_s": _r(now_s - o.recv_s),
                           "health": self.obstacle_health(o, now_s)}
                          for (fleet, oid), o in sorted(self.obstacles.items())],
            "messages": self.messages,
            "alarms": sum(bool(v["alarms"]) for v in vehicles),
            "errors": {"total": sum(self.errors.values()), "by_key": by_key,
                       "last": self.last_error},
        }

    def _fleets(self, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """One entry per fleet heard: its vehicles, formations, mission and health (``lost``:
        every vehicle of it gone, ``live`` otherwise)."""
        names = sorted({v["fleet"] for v in rows} | set(self.t0_s))
        out = []
        for name in names:
            own = [v for v in rows if v["fleet"] == name]
            gone = sum(v["link"]["health"] == "gone" for v in own)
            t0_s = self.t0_s.get(name)
            out.append({"name": name, "vehicles": len(own), "gone": gone,
                        "formations": sorted({v["formation"] for v in own
                                              if v["formation"] is not None}),
                        "health": "lost" if own and gone == len(own) else "live",
                        "mission": None if t0_s is None else {
                            "t0_s": t0_s, "time_s": self._mission_time_s(name, t0_s)}})
        return out

    # ---- formations: waypoint, ETA, last command ------------------------------------------
    def _formations(self, now_s: float) -> list[dict[str, Any]]:
        """One entry per formation heard (or named by the fleet file): see the module doc."""
        members: dict[tuple[str, str], set[int]] = {}
        for (fleet, vid), entry in self.vehicles.items():
            if entry.state is not None:
                members.setdefault((fleet, entry.state.formation), set()).add(vid)
        if self.fleet is not None:
            for vid, formation in self.fleet_formations.items():
                members.setdefault((self.fleet, formation), set()).add(vid)
        return [self._formation(fleet, name, sorted(ids), now_s)
                for (fleet, name), ids in sorted(members.items())]

    def _formation(self, fleet: str, name: str, ids: list[int], now_s: float) -> dict[str, Any]:
        heard = [(vid, e) for vid in ids if (e := self.vehicles.get((fleet, vid))) is not None
                 and e.state is not None and e.state.formation == name
                 and self.health(e, now_s) != "gone"]
        keys = Counter((e.state.route_id, e.state.waypoint) for _, e in heard)  # type: ignore[union-attr]
        waypoint = eta = None
        if keys:
            (route_id, index), _ = max(keys.items(), key=lambda kv: (kv[1], kv[0]))
            n = self.route_length(fleet, name, route_id)
            waypoint = {"route_id": route_id, "index": index, "i": index + 1, "n": n,
                        "agree": len(keys) == 1,
                        "members_at": [{"route_id": r, "index": i, "members": c}
                                       for (r, i), c in sorted(keys.items())]}
            fresh = [e.state for _, e in heard if self.health(e, now_s) in ("ok", "no token")
                     and (e.state.route_id, e.state.waypoint) == (route_id, index)]  # type: ignore[union-attr]
            eta = _eta(fresh)  # type: ignore[arg-type]
        else:
            eta = {"s": None, "distance_m": None, "closing_mps": None,
                   "why": "no member state heard"}
        return {"fleet": fleet, "name": name, "members": ids, "waypoint": waypoint, "eta": eta,
                "command": self._last_command(fleet, name, ids, now_s),
                "fence": self._formation_fence(fleet, name, ids)}

    # ---- the fence ---------------------------------------------------------------------------
    def _command_fence(self, fleet: str, command: MissionCommand) -> Fence | None | ValueError:
        key = (fleet, command.seq)
        if key not in self._fences:
            try:
                self._fences[key] = fence_from_flat(command.fence)
            except ValueError as exc:
                self._fences[key] = exc
            if len(self._fences) > 4 * MAX_COMMANDS:  # bounded as the commands kept
                del self._fences[next(iter(self._fences))]
        return self._fences[key]

    def fence_of(self, fleet: str, formation: str, vid: int) -> tuple[Fence | None, str] | None:
        """The fence vehicle ``vid`` flies as far as the bus and the fleet file tell, and where
        it comes from (``command <seq>``, ``fleet file``); None: not knowable here."""
        for seq in sorted(self.commands.get(fleet, {}), reverse=True):
            entry = self.commands[fleet][seq]
            c, answer = entry.command, entry.answers.get(vid)
            if c is None or c.action != "fence" or (c.formations and formation not in c.formations) \
                    or answer is None or not answer.accepted:
                continue
            fence = self._command_fence(fleet, c)
            if not isinstance(fence, ValueError):
                return fence, f"command {seq}"
        if fleet == self.fleet and self.fleet_fence is not None:
            return self.fleet_fence[0], "fleet file"
        return None

    def _formation_fence(self, fleet: str, name: str, ids: list[int]) -> dict[str, Any] | None:
        """The formation's fence line: the members' fence (the most members' when they differ),
        its zones and margin, where it comes from, and whether every member flies it."""
        flown = {vid: f for vid in ids if (f := self.fence_of(fleet, name, vid)) is not None}
        if not flown:
            return None
        sources = Counter(source for _, source in flown.values())
        source, _ = max(sources.items(), key=lambda kv: (kv[1], kv[0]))
        fence = next(f for f, s in flown.values() if s == source)
        px4 = source == "fleet file" and self.fleet_fence is not None and self.fleet_fence[1]
        return {**fence_summary(fence), "source": source, "agree": len(sources) == 1,
                "from_px4": bool(px4),
                "members": [{"id": vid, "source": flown[vid][1] if vid in flown else None}
                            for vid in ids]}

    def _fence_clearances(self) -> dict[tuple[str, int], dict[str, Any]]:
        """Each vehicle's distance to the edge of the fence it flies, one numpy pass per fence
        (a call costs about as much for one point as for a hundred)."""
        groups: dict[tuple[str, str], tuple[Fence, list[tuple[str, int]]]] = {}
        for key, entry in self.vehicles.items():
            s = entry.state
            flown = None if s is None else self.fence_of(entry.fleet, s.formation, entry.id)
            if flown is not None and flown[0] is not None:
                groups.setdefault((entry.fleet, flown[1]), (flown[0], []))[1].append(key)
        out = {}
        for (_, source), (fence, keys) in groups.items():
            points = np.array([self.vehicles[k].state.position_ned_m[:2] for k in keys],  # type: ignore[union-attr]
                              dtype=float)
            for k, clearance in zip(keys, fence.clearance_m(points)):
                out[k] = {"clearance_m": _r(float(clearance)), "margin_m": fence.margin_m,
                          "source": source}
        return out

    def _last_command(self, fleet: str, name: str, ids: list[int], now_s: float
                      ) -> dict[str, Any] | None:
        mine = set(ids)
        for seq in sorted(self.commands.get(fleet, {}), reverse=True):
            entry = self.commands[fleet][seq]
            c = entry.command
            if not ((c is not None and (not c.formations or name in c.formations))
                    or mine & set(entry.answers)):
                continue
            answers = [{"id": vid, "accepted": a.accepted if a else None,
                        "reason": a.reason if a else None, "status": a.status if a else None}
                       for vid in ids for a in [entry.answers.get(vid)]]
            return {"seq": seq, "action": entry.action, "heard": c is not None,
                    "formations": list(c.formations) if c is not None else None,
                    "age_s": _r(now_s - entry.recv_s),
                    "accepted": sum(a["accepted"] is True for a in answers),
                    "refused": sum(a["accepted"] is False for a in answers),
                    "unanswered": sum(a["accepted"] is None for a in answers),
                    "answers": answers}
        return None

    def _mission_time_s(self, fleet: str, t0_s: float) -> float | None:
        """Scenario time of the fleet's newest state heard: right live and in a replay at any
        speed."""
        newest = [v.state.t_meas_s for v in self.vehicles.values()
                  if v.state is not None and v.fleet == fleet]
        return _r(max(newest) - t0_s) if newest else None

    def _vehicle_row(self, entry: VehicleEntry, now_s: float, trails: bool,
                     fence: dict[str, Any] | None = None) -> dict[str, Any]:
        health = self.health(entry, now_s)
        s, d = entry.state, entry.decision
        # A gone vehicle's process left: its last mode and arming are history, not its state.
        gone = health == "gone"
        row: dict[str, Any] = {
            "fleet": entry.fleet, "id": entry.id, "formation": s.formation if s else None,
            "status": "gone" if gone else s.status if s else None,
            "last_status": s.status if s else None,
            "mode": s.mode if s and not gone else None,
            "armed": s.armed if s and not gone else None,
            "position_ned_m": _rv(s.position_ned_m) if s else None,
            "speed_mps": _r(math.hypot(*s.velocity_ned_mps)) if s else None,
            "target_ned_m": _rv(s.target_ned_m) if s else None,
            "distance_to_target_m": _r(math.dist(s.position_ned_m, s.target_ned_m)) if s else None,
            "nearest_obstacle": self._nearest_obstacle(s, now_s) if s else None,
            "nearest_neighbour": self._nearest_neighbour(entry, now_s) if s else None,
            "fence": fence,
            "decision": None if d is None else {
                "feasible": d.feasible, "group": d.group, "part": d.part, "basis": d.basis,
                "missing": list(d.missing), "compute_ms": _r(d.compute_s * 1e3),
                "latency_ms": _r(d.latency_s * 1e3),
                "time_to_collision_s": _r(d.time_to_collision_s)},
            "age_s": _r(now_s - entry.last_recv_s) if entry.messages else None,
            "clock": _clock(s),
            "link": {"health": health, "alive": entry.alive, "messages": entry.messages,
                     "rate_hz": _r(sum(t > now_s - RATE_WINDOW_S for t in entry.recv_s)
                                   / RATE_WINDOW_S)},
        }
        alarms = [health] if health in ("stale", "gone") else []
        if d is not None and not d.feasible:
            alarms.append("infeasible")
        if s is not None and s.status == "failsafe":
            alarms.append("failsafe")
        if row["clock"] is not None and row["clock"]["beyond_bound"]:
            alarms.append("clock offset")
        for what in ("nearest_obstacle", "nearest_neighbour"):
            near = row[what]
            if near is not None and near["clearance_m"] < 0.0:
                alarms.append(f"{what.split('_')[1]} clearance")
        if row["fence"] is not None and row["fence"]["clearance_m"] is not None \
                and row["fence"]["clearance_m"] < 0.0:
            alarms.append("outside fence")
        row["alarms"] = alarms
        if trails:
            row["trail_ned_m"] = [_rv(p) for p in entry.trail]
        return row

    def _nearest_obstacle(self, s: VehicleState, now_s: float) -> dict[str, Any] | None:
        """Closest obstacle surface; clearance = distance to the centre - radius (the limit)."""
        best: dict[str, Any] | None = None
        for (fleet, oid), o in self.obstacles.items():
            if self.obstacle_health(o, now_s) == "ended":
                continue
            dist = math.dist(s.position_ned_m, _moved(o.track.centre_ned_m, o.track.velocity_ned_mps,
                                                  s.t_meas_s - o.track.t_meas_s))
            if best is None or dist - o.track.radius_m < best["clearance_m"]:
                best = {"fleet": fleet, "id": oid, "distance_m": _r(dist),
                        "clearance_m": _r(dist - o.track.radius_m)}
        return best

    def _nearest_neighbour(self, me: VehicleEntry, now_s: float) -> dict[str, Any] | None:
        """Closest other vehicle (of any fleet watched) heard within forget_s; clearance =
        distance - d_safe."""
        s = me.state
        assert s is not None
        best: dict[str, Any] | None = None
        for key, other in self.vehicles.items():
            o = other.state
            if other is me or o is None or now_s - other.last_recv_s > self.forget_s:
                continue
            dist = math.dist(s.position_ned_m, _moved(o.position_ned_m, o.velocity_ned_mps,
                                                  s.t_meas_s - o.t_meas_s))
            if best is None or dist < best["distance_m"]:
                best = {"fleet": key[0], "id": key[1], "distance_m": _r(dist),
                        "clearance_m": _r(dist - self.d_safe_m)}
        return best


def _eta(states: list[VehicleState]) -> dict[str, Any]:
    """The ETA rule of the module doc over the members' fresh states on one route key."""
    none: dict[str, Any] = {"s": None, "distance_m": None, "closing_mps": None}
    if not states:
        return {**none, "why": "no fresh member state"}
    off = sorted({s.status for s in states} - _ON_ROUTE)
    if off:
        return {**none, "why": f"members {', '.join(off)}: not flying the route"}
    t_s = max(s.t_meas_s for s in states)
    k = len(states)
    pos = [sum(_moved(s.position_ned_m, s.velocity_ned_mps, t_s - s.t_meas_s)[i]
               for s in states) / k for i in range(3)]
    target = [sum(s.target_ned_m[i] for s in states) / k for i in range(3)]
    vel = [sum(s.velocity_ned_mps[i] for s in states) / k for i in range(3)]
    gap = [a - b for a, b in zip(target, pos)]
    distance_m = math.hypot(*gap)
    if distance_m <= AT_WAYPOINT_M:
        return {"s": 0.0, "distance_m": _r(distance_m), "closing_mps": None,
                "why": "at the waypoint"}
    closing = sum(v * g for v, g in zip(vel, gap)) / distance_m
    if closing < MIN_CLOSING_MPS:
        return {"s": None, "distance_m": _r(distance_m), "closing_mps": _r(closing),
                "why": f"not closing (below {MIN_CLOSING_MPS:g} m/s toward it)"}
    return {"s": _r(distance_m / closing, 1), "distance_m": _r(distance_m),
            "closing_mps": _r(closing), "why": None}


def _moved(p: tuple[float, ...], v: tuple[float, ...], dt_s: float) -> tuple[float, ...]:
    dt_s = max(-MAX_EXTRAPOLATION_S, min(MAX_EXTRAPOLATION_S, dt_s))
    return tuple(a + b * dt_s for a, b in zip(p, v))


def _r(x: float, digits: int = 3) -> float | None:
    """Rounded for display; None for inf/NaN (JSON has neither)."""
    return round(x, digits) if math.isfinite(x) else None


def _rv(v: tuple[float, ...]) -> list[float]:
    return [round(x, 3) for x in v]


def _clock(s: VehicleState | None) -> dict[str, Any] | None:
    """The sender's host clock against its vehicle's GPS time (:mod:`companion.vehicleclock`):
    the offset in ms (None: not measured yet), its time base, and whether it is beyond the
    default bound the consensus tolerates (a vehicle refuses to take off beyond its own)."""
    if s is None:
        return None
    offset_ms = _r(s.clock_offset_s * 1e3) if s.clock_known else None
    return {"offset_ms": offset_ms, "time_base": s.time_base,
            "beyond_bound": s.clock_known and abs(s.clock_offset_s) > DEFAULT_MAX_OFFSET_S}
