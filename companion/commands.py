"""Operator commands on the fleet bus: the vehicle's rules for accepting one (pure), and the
sender's side (publish one, collect every addressed vehicle's answer).

Answers go on an ack key per vehicle (``fleet/<f>/vehicles/<id>/ack``), not Zenoh query/reply:
the access control already binds ``vehicles/<id>/*`` to vehicle ``id``'s certificate, so an
answer is as authentic as that vehicle's state with no new rule; the monitor and recorders
hear the answers like any sample (a reply reaches only the querier); and a command is one put
that reaches the members of a shared session once (a queryable per daemon would be answered
per session). The sender waits for exactly the vehicles it addressed (from the fleet file).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import zenoh

from .keys import Keys
from .scenario import altitude_problems
from .schema import (
    SCHEMA_VERSION,
    Action,
    BadPayload,
    CommandAck,
    MissionCommand,
    Status,
    Vec3,
    WaypointRow,
    decode,
    encode,
)

__all__ = ["ACTIONS", "ANSWER_TIMEOUT_S", "MAX_AHEAD_S", "MAX_LATE_S", "Answer", "CommandBook",
           "Commander", "addressed", "new_seq", "verdict"]

ACTIONS: tuple[Action, ...] = ("go", "hold", "resume", "land", "abort", "goto", "route", "shape",
                               "return", "fence")
#: Commands that give the formation new targets (checked by the route rules as well).
RETASKS: frozenset[Action] = frozenset({"goto", "route", "shape", "return"})
#: The CLI's wait for every addressed vehicle's answer, seconds.
ANSWER_TIMEOUT_S = 1.0
#: A command to act further ahead than this is refused (a mistaken or hostile clock).
MAX_AHEAD_S = 60.0
#: A command whose effective time passed longer ago than this is refused (stale: delayed on
#: the way, or a replay); every member would otherwise act on a different, late tick.
MAX_LATE_S = 1.0

#: Phases in which the vehicle flies the formation's targets (``go`` is refused there).
_FLYING: frozenset[Status] = frozenset({"flying", "arrived", "holding"})
#: Phases before the mission's go in which the vehicle is (or will be) in the air.
_BEFORE_GO: frozenset[Status] = frozenset({"starting", "takeoff", "positioning", "ready"})


def new_seq(now_s: float | None = None) -> int:
    """A sequence number for a command issued now: microseconds of the wall clock, so separate
    invocations of the CLI (no shared counter) still increase."""
    return int((time.time() if now_s is None else now_s) * 1e6)


def addressed(formations: Iterable[str], fleet_formations: Mapping[int, str]) -> list[int]:
    """The vehicles a command for ``formations`` (empty: all) addresses, in id order."""
    wanted = set(formations)
    return sorted(v for v, f in fleet_formations.items() if not wanted or f in wanted)


def unknown_formations(formations: Iterable[str], fleet_formations: Mapping[int, str]) -> list[str]:
    known = set(fleet_formations.values())
    return [f for f in formations if f not in known]


def _formation_name(name: str) -> str:
    return repr(name) if name else "'' (the unnamed one)"


def verdict(action: Action, phase: Status, go_set: bool) -> tuple[bool, str]:
    """Whether a vehicle in ``phase`` accepts ``action`` (``go_set``: it has the mission's t0
    already), and the reason said with the answer."""
    if phase == "stopped":
        return False, "the companion is shutting down"
    if action == "go":
        if phase in _FLYING:
            return False, f"already flying ({phase}): go starts a mission once; after a hold, resume"
        if go_set:
            return False, "the mission's go was already given (its t0 is set)"
        if phase in _BEFORE_GO:
            return True, "the mission starts at the effective time"
        return False, f"cannot start a mission while {phase}"
    if action == "hold":
        if phase == "holding":
            return True, "already holding"
        if phase in ("flying", "arrived"):
            return True, "holding position in offboard, still avoiding"
        return False, f"not flying the mission ({phase}): nothing to hold"
    if action == "resume":
        if phase == "holding":
            return True, "flying the targets again"
        return False, f"not holding ({phase}): nothing to resume"
    if action == "land":
        if phase == "landing":
            return True, "already landing"
        if phase in ("starting", "takeoff"):
            return False, f"still setting up ({phase}): not in offboard yet; stop the companion " \
                          "to abort the setup"
        return True, "landing (PX4 Land)"
    if action in ("goto", "route", "shape"):
        what = {"goto": "target", "route": "route", "shape": "shape"}[action]
        if phase in _FLYING or phase in _BEFORE_GO:
            return True, ("flying to the new target" if action == "goto" else
                          f"flying the new {what}") if phase in _FLYING else \
                f"the new {what} is flown after the go"
        return False, f"cannot change the {what} while {phase}"
    if action == "fence":
        if phase in _FLYING or phase in ("positioning", "ready"):
            return True, "the new fence is flown from the effective time"
        return False, f"cannot change the fence while {phase}"
    if action == "return":
        if phase in _FLYING:
            return True, "flying back to the start slots, still avoiding"
        return False, f"not flying the mission ({phase}): nothing to return from"
    # abort
    if phase in ("starting", "takeoff"):
        return False, f"still setting up ({phase}): stop the companion to abort the setup"
    if phase == "aborted":
        return True, "already aborted (PX4 holds)"
    return True, "offboard stopped: PX4 Hold, no avoidance"


@dataclass
class CommandBook:
    """One vehicle's view of the commands of its fleet: the sequence numbers seen, and the one
    accepted command waiting for its effective time. Pure (the caller gives the clock)."""

    vehicle: int
    formation: str
    fleet_formations: Mapping[int, str]
    #: The vehicle's fleet-file target (a ``goto`` offsets it) and the altitude limits a new
    #: target must keep (``min_altitude_m``/``max_altitude_m``; None: none).
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    floor_m: float | None = None
    ceiling_m: float | None = None
    #: The highest sequence number seen (accepted or refused): a repeat or an older one is
    #: refused, so a replay can never act, and neither can a command overtaken by a newer one.
    last_seq: int = -1
    pending: MissionCommand | None = None
    #: More reasons to refuse a command that retasks the formation (goto, route, shape,
    #: return): the route rules (:mod:`companion.routes`), the same for every member.
    retask_problems: Callable[[MissionCommand], list[str]] | None = None
    #: Reasons to refuse a ``fence`` command: its zones, this vehicle's own position and the
    #: targets in force (:meth:`companion.daemon.Daemon.fence_problems`).
    fence_problems: Callable[[MissionCommand], list[str]] | None = None

    def is_for_me(self, command: MissionCommand) -> bool:
        """Whether the command addresses this vehicle's formation; a command naming a
        formation unknown to the fleet file addresses everyone, who all refuse it."""
        return (not command.formations or self.formation in command.formations
                or bool(unknown_formations(command.formations, self.fleet_formations)))

    def receive(self, command: MissionCommand, phase: Status, go_set: bool, now_s: float
                ) -> tuple[bool, str]:
        """Accept (and keep as pending) or refuse ``command``, with the reason."""
        if command.seq <= self.last_seq:
            what = "a duplicate" if command.seq == self.last_seq else "stale"
            return False, f"sequence number {command.seq} is {what} (last seen {self.last_seq})"
        self.last_seq = command.seq
        unknown = unknown_formations(command.formations, self.fleet_formations)
        if unknown:
            names = sorted(set(self.fleet_formations.values()))
            return False, (f"unknown formation {', '.join(map(_formation_name, unknown))}; "
                           f"the fleet's: {', '.join(map(_formation_name, names))}")
        if command.t_effective_s > now_s + MAX_AHEAD_S:
            return False, f"effective time more than {MAX_AHEAD_S:g} s ahead (a clock problem?)"
        if command.t_effective_s < now_s - MAX_LATE_S:
            return False, (f"effective time {now_s - command.t_effective_s:.1f} s ago: stale "
                           "(members would switch on different ticks)")
        if self.pending is not None and command.action != "abort":
            return False, (f"command {self.pending.seq} ({self.pending.action}) is still pending "
                           f"until t = {self.pending.t_effective_s:.3f}")
        ok, why = verdict(command.action, phase, go_set)
        if ok and command.action == "goto":
            new = self.goto_target(command)
            problems = [why for _, why in altitude_problems({"target": new}, self.floor_m,
                                                             self.ceiling_m)]
            if new[2] >= 0.0:
                problems.insert(0, f"target {list(new)} is not above the fleet origin's "
                                   f"altitude (d = {new[2]:g} >= 0): on or under the ground")
            if problems:
                return False, "; ".join(problems)
        if ok and command.action in RETASKS and self.retask_problems is not None:
            problems = self.retask_problems(command)
            if problems:
                return False, "; ".join(problems)
        if ok and command.action == "fence" and self.fence_problems is not None:
            problems = self.fence_problems(command)
            if problems:
                return False, "; ".join(problems)
        if ok and command.action != "go":  # a go only sets the mission's t0
            self.pending = command
        return ok, why

    def goto_target(self, command: MissionCommand) -> tuple[float, float, float]:
        """This vehicle's target after ``command`` (a ``goto``)."""
        t, d = self.target, command.offset_ned_m
        return t[0] + d[0], t[1] + d[1], t[2] + d[2]

    def due(self, slot_s: float) -> MissionCommand | None:
        """The pending command if its effective time has come at the tick of ``slot_s``."""
        if self.pending is not None and slot_s >= self.pending.t_effective_s:
            command, self.pending = self.pending, None
            return command
        return None


# ---- the sender's side ---------------------------------------------------------------------
@dataclass(frozen=True)
class Answer:
    """One addressed vehicle's answer; ``ack`` None: none within the timeout."""

    vehicle: int
    ack: CommandAck | None

    @property
    def accepted(self) -> bool:
        return self.ack is not None and self.ack.accepted

    def line(self) -> str:
        if self.ack is None:
            return f"vehicle {self.vehicle}: no answer"
        verdict_ = "accepted" if self.ack.accepted else "REFUSED"
        return f"vehicle {self.vehicle}: {verdict_} ({self.ack.status}): {self.ack.reason}"


@dataclass
class Commander:
    """Sends commands as the ``mission`` role on ``session`` and collects the answers. The ack
    subscriber is declared at construction, so no answer is missed by a late subscription."""

    session: zenoh.Session
    keys: Keys
    fleet_formations: Mapping[int, str]
    _acks: dict[int, dict[int, CommandAck]] = field(default_factory=dict)
    _cond: threading.Condition = field(default_factory=threading.Condition)
    #: Answers that did not decode, or came on a key of another vehicle than they name.
    bad_answers: int = 0

    def __post_init__(self) -> None:
        self._subscriber = self.session.declare_subscriber(self.keys.all_acks, self._on_ack)

    def _on_ack(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            ack = decode(sample.payload.to_bytes())
        except BadPayload:
            ack = None
        with self._cond:
            if not isinstance(ack, CommandAck) or key != self.keys.ack(ack.id):
                self.bad_answers += 1
                return
            self._acks.setdefault(ack.seq, {}).setdefault(ack.id, ack)  # the first answer counts
            self._cond.notify_all()

    def send(self, action: Action, formations: Iterable[str] = (), lead_s: float = 0.5,
             t_effective_s: float | None = None, seq: int | None = None,
             offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
             waypoints: Iterable[WaypointRow] = (), slots: Iterable[Vec3] = (),
             fence: Iterable[float] = ()) -> MissionCommand:
        """Publish a command acting ``lead_s`` from now (or at ``t_effective_s``); ``fence``:
        a ``fence`` command's zones, flat (:func:`companion.geofence.fence_to_flat`)."""
        now = time.time()
        command = MissionCommand(SCHEMA_VERSION, new_seq(now) if seq is None else seq, action,
                                 now + lead_s if t_effective_s is None else t_effective_s,
                                 tuple(formations), now, offset_ned_m,
                                 tuple(float(x) for row in waypoints for x in row),
                                 tuple(float(x) for row in slots for x in row),
                                 tuple(float(x) for x in fence))
        self.session.put(self.keys.command, encode(command))
        return command

    def answers(self, command: MissionCommand, timeout_s: float = ANSWER_TIMEOUT_S,
                vehicles: Iterable[int] | None = None) -> list[Answer]:
        """Every addressed vehicle's answer to ``command``, waiting at most ``timeout_s`` from
        now for the missing ones. ``vehicles``: who must answer (default: the fleet file's
        members of the addressed formations; for an unknown formation, every vehicle)."""
        if vehicles is None:
            unknown = unknown_formations(command.formations, self.fleet_formations)
            vehicles = addressed(() if unknown else command.formations, self.fleet_formations)
        wanted = list(vehicles)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                got = self._acks.get(command.seq, {})
                left = deadline - time.monotonic()
                if all(v in got for v in wanted) or left <= 0:
                    return [Answer(v, got.get(v)) for v in wanted]
                self._cond.wait(left)

    def command(self, action: Action, formations: Iterable[str] = (), lead_s: float = 0.5,
                timeout_s: float = ANSWER_TIMEOUT_S, t_effective_s: float | None = None,
                offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                waypoints: Iterable[WaypointRow] = (), slots: Iterable[Vec3] = (),
                fence: Iterable[float] = ()) -> tuple[MissionCommand, list[Answer]]:
        """Send a command and wait for its answers (what ``companion mission`` does)."""
        command = self.send(action, formations, lead_s, t_effective_s, offset_ned_m=offset_ned_m,
                            waypoints=waypoints, slots=slots, fence=fence)
        return command, self.answers(command, timeout_s)

    def close(self) -> None:
        self._subscriber.undeclare()
