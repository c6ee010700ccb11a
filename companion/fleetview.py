"""What one daemon knows of its fleet: a short history of every vehicle's published states and
of the obstacle tracks, and the snapshots the cross-process consensus decides on.

The consensus needs no negotiation round: every member keeps the same history (the same
messages, as published), so for one snapshot time ``T`` every member builds the same
:class:`FormationState`, and :func:`companion.plans.decide_shared` (the members' shared rows
combined by :func:`companion.avoidance.plan_formation`) gives every member the same common
acceleration. ``T`` is the tick's time minus a lag, floored to the control period,
so all members' ticks in one slot pick the same ``T``.

Member classes at ``T``, by the age of a member's newest state with ``t_meas <= T``:

- ``age <= usable_age_s`` (3 control periods): in the snapshot;
- ``usable_age_s < age <= staleness_s``: *missing* (late, dropped, just died): this tick every
  member avoids on its own (individual avoidance, the others as extrapolated neighbours);
- ``age > staleness_s``: the formation goes on without it, but it is still avoided until
  ``forget_s``: a silent vehicle's PX4 fails over to Hold, so it is predicted braking to a stop
  (stop point per axis at ``brake_mps2``, velocity 0) with a radius growing with its age (capped
  at ``SILENT_GROWTH_CAP_S``), not dead-reckoned on at its last velocity;
- never heard, or older than ``forget_s``: forgotten.

Obstacle tracks are avoided until ``forget_s`` too: a silent obstacle is predicted from its
last track (it keeps moving; no braking) with a radius growing with its age.

The view holds every vehicle the daemon hears, of its own fleet and the fleets it admits
(``[fleet] admit``: it subscribes to no other), keyed by
``(fleet, id)`` (ids of different fleets may clash; they are different vehicles). Members are
the vehicles of the daemon's own fleet that name its own formation; every other vehicle is
avoided, cooperatively (it avoids too: a reciprocal cone) while it is heard, and as a
non-cooperative sphere braking to a stop once it is silent (a vanished fleet's vehicles are
avoided by their last state, predicted, until ``forget_s``).

Members share plan rows (:class:`PlanRow`, carried by their states): each member's feasible
set on a snapshot, so that no member evaluates every member (see :mod:`companion.plans`).
"""

from __future__ import annotations

import bisect
import enum
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .avoidance import FormationState, Spheres
from .plausibility import Plausibility
from .schema import ObstacleTrack, VehicleState

#: A state from further in the future than this (clock skew, forged) is refused.
FUTURE_TOLERANCE_S = 0.05
#: Statuses of a member that flies the formation's common acceleration; a member in another
#: status (positioning, failsafe, landing, ...) is only avoided, as a sphere of ``d_safe``.
FORMATION_STATUSES = frozenset({"flying", "arrived", "holding"})
#: Tracks of one obstacle closer in measurement time than this are refused (counted): a tracker
#: flooding the bus (10 kHz) costs every view at most 100 tracks a second per obstacle, and a
#: history of ``history_s`` holds at most ``100 * history_s`` of them.
OBSTACLE_MIN_INTERVAL_S = 0.01
#: A silent vehicle's radius stops growing after this age (it is braked and hovering by then).
SILENT_GROWTH_CAP_S = 3.0


class Added(enum.Enum):
    """What became of a state or track offered to the view; true only when it was added."""

    ADDED = "added"
    #: Already held (our own state echoed by the bus): harmless, not counted.
    DUPLICATE = "duplicate"
    #: Refused, counted in ``FleetView.refused``: bad input.
    FROM_FUTURE = "measured in the future (clock skew or forged)"
    WRONG_INDEX = "member disagrees on the member order"
    BAD_RADIUS = "radius not positive"
    IMPLAUSIBLE = "moved further than its limits allow"
    TOO_SOON = f"tracked more often than {1.0 / OBSTACLE_MIN_INTERVAL_S:g} Hz"

    def __bool__(self) -> bool:
        return self is Added.ADDED

    @property
    def refused(self) -> bool:
        return self not in (Added.ADDED, Added.DUPLICATE)


@dataclass(frozen=True)
class PlanRow:
    """One member's evaluation of one snapshot, as it shared it."""

    feasible: np.ndarray  # (K,) bool
    index: int
    ok: bool
    #: The mask as shared on the bus (``numpy.packbits``, 167 bytes for 1331): what is
    #: published, and what a combination's digest hashes.
    packed: bytes


#: A vehicle on the network: (fleet, id).
VehicleKey = tuple[str, int]


@dataclass(frozen=True)
class Snapshot:
    time_s: float
    #: Member ids in the snapshot, in member order; ``state`` rows follow it.
    ids: list[int]
    state: FormationState
    #: Members that should be there but have no usable state for ``time_s``.
    missing: list[int]
    #: Vehicles seen at ``time_s`` that do not fly the formation (centre, velocity, age; radius
    #: 0; cooperative while heard, not once silent).
    others: Spheres
    #: Every tracked obstacle as of ``time_s`` (:meth:`FleetView.obstacles_at`).
    obstacles: Spheres
    _avoid: dict[float, tuple[Spheres, Spheres]] = field(default_factory=dict, repr=False,
                                                         compare=False)

    def others_avoided(self, d_safe_m: float) -> Spheres:
        """The :attr:`others` as spheres of ``d_safe_m`` (:func:`as_obstacles`), built once."""
        return self._avoided(d_safe_m)[0]

    def avoid(self, d_safe_m: float) -> Spheres:
        """Everything a member avoids at ``time_s``: the obstacles and
        :meth:`others_avoided`. Built once per snapshot: the daemons sharing a view get the
        same object, by which :class:`companion.plans.Combinations` keeps what it computed."""
        return self._avoided(d_safe_m)[1]

    def _avoided(self, d_safe_m: float) -> tuple[Spheres, Spheres]:
        pair = self._avoid.get(d_safe_m)
        if pair is None:
            others = as_obstacles(self.others, d_safe_m)
            pair = self._avoid[d_safe_m] = (others, Spheres.concat(self.obstacles, others))
        return pair


def as_obstacles(others: Spheres, d_safe_m: float) -> Spheres:
    """Vehicles outside the formation are avoided as spheres of ``d_safe``: reciprocally
    (cooperative) while they are heard, fully once silent."""
    return Spheres(others.centre_ned_m, others.velocity_ned_mps,
                   np.full(len(others), d_safe_m), others.age_s, others.cooperative)


class _History:
    """States of one object sorted by measurement time, pruned to ``keep_s``."""

    def __init__(self) -> None:
        self.times: deque[float] = deque()
        self.items: deque[VehicleState | ObstacleTrack] = deque()

    def add(self, t_s: float, item: VehicleState | ObstacleTrack, keep_s: float) -> bool:
        if self.times and t_s <= self.times[-1]:
            if t_s in self.times:
                return False  # a duplicate (our own state echoed by the bus)
            i = bisect.bisect(list(self.times), t_s)
            self.times.insert(i, t_s)
            self.items.insert(i, item)
        else:
            self.times.append(t_s)
            self.items.append(item)
        # Prune what is older than keep_s, but keep the newest item at or before the cutoff: so
        # ``at(T)`` for any T after the cutoff is the same before and after (the view's cached
        # snapshots rely on it), and a vehicle back from a silence longer than keep_s is still
        # seen at a T inside the silence, as silent, not as never heard.
        cutoff = self.times[-1] - keep_s
        while len(self.times) > 1 and self.times[1] <= cutoff:
            self.times.popleft()
            self.items.popleft()
        return True

    def holds_newest(self, item: VehicleState | ObstacleTrack) -> bool:
        """Whether ``item`` (the same object, or an equal one) is already the newest held."""
        return bool(self.items) and (self.items[-1] is item or self.items[-1] == item)

    def at(self, t_s: float) -> VehicleState | ObstacleTrack | None:
        """The newest item measured at or before ``t_s``."""
        i = bisect.bisect_right(self.times, t_s)
        return self.items[i - 1] if i else None


class FleetView:
    def __init__(self, members: list[int], own_id: int, period_s: float, snapshot_lag_s: float,
                 staleness_s: float, history_s: float, forget_s: float = 10.0,
                 brake_mps2: tuple[float, float, float] = (3.0, 3.0, 3.0), fleet: str = "",
                 formation: str = "", candidates: int = 0, v_max_mps: float = 20.0) -> None:
        self.members = sorted(members)
        self.own_id = own_id
        self.fleet = fleet
        self.formation = formation
        #: Length of a plan row's mask (the candidate grid); 0: plan rows are ignored.
        self.candidates = candidates
        self.period_s = period_s
        self.snapshot_lag_s = snapshot_lag_s
        self.staleness_s = staleness_s
        self.history_s = max(history_s, staleness_s + snapshot_lag_s)
        self.usable_age_s = 3.0 * period_s
        self.forget_s = max(forget_s, staleness_s)
        self.brake_mps2 = np.asarray(brake_mps2, dtype=float)
        self._brake = tuple(float(b) for b in brake_mps2)
        self.vehicles: dict[VehicleKey, _History] = {}
        self.obstacles: dict[str, _History] = {}
        #: Plan rows of the members, by member id and snapshot slot (time / period).
        self.plans: dict[int, dict[int, PlanRow]] = {}
        self.refused = 0
        #: Teleporting states and tracks are refused (:mod:`companion.plausibility`).
        self.plausible = Plausibility(v_max_mps, brake_mps2, fleet)
        #: Why the last refused sample was refused, in detail.
        self.refused_why = ""
        #: Snapshots by time, kept until a state or track measured at or before that time
        #: arrives: a snapshot is a pure function of the histories up to its time, and a member
        #: builds the one it decides on one tick after it built it to plan its row ahead (and
        #: the daemons sharing a view, :mod:`companion.pack`, build the same ones).
        self._snapshots: dict[float, Snapshot] = {}
        #: The sample object last taken (added, or held already). The daemons sharing a view
        #: are each offered every sample in turn; those after the first skip it by identity.
        self.taken: VehicleState | ObstacleTrack | None = None
        #: Members whose daemons decide on this view (its own member, or the daemons of one
        #: process sharing it): their rows of a snapshot are evaluated in one batch
        #: (:func:`companion.plans.own_row`).
        self.deciders: set[int] = set()

    def is_member(self, state: VehicleState, fleet: str | None = None) -> bool:
        """Whether ``state`` is of a vehicle that flies in this daemon's formation."""
        return ((self.fleet if fleet is None else fleet) == self.fleet
                and state.id in self.members and state.formation == self.formation)

    def add_state(self, state: VehicleState, now_s: float, fleet: str | None = None) -> Added:
        """Keep ``state`` of a vehicle of ``fleet`` (default: this daemon's own fleet)."""
        fleet = self.fleet if fleet is None else fleet
        history = self.vehicles.get((fleet, state.id))
        if history is not None and history.holds_newest(state):
            self.taken = state
            return Added.DUPLICATE  # our own state echoed, or an equal copy
        if state.t_meas_s > now_s + FUTURE_TOLERANCE_S:
            return self._refuse(Added.FROM_FUTURE)
        member = self.is_member(state, fleet)
        if member and state.index != self.members.index(state.id):
            return self._refuse(Added.WRONG_INDEX)
        if (why := self.plausible.check(state, fleet)) is not None:
            return self._refuse(Added.IMPLAUSIBLE, why)
        if history is None:  # not setdefault(key, _History()): that built one every sample
            history = self.vehicles[(fleet, state.id)] = _History()
        added = _added(history.add(state.t_meas_s, state, self.history_s))
        self.taken = state
        if added:
            _forget_from(self._snapshots, state.t_meas_s)
            if member and self.candidates and state.plan_feasible:
                self._add_plan(state)
        return added

    def _add_plan(self, state: VehicleState) -> None:
        if len(state.plan_feasible) != (self.candidates + 7) // 8 or not (
                0 <= state.plan_index < self.candidates):
            self.refused += 1  # a row of another grid: computed locally instead
            return
        # unpackbits gives 0 and 1 bytes: viewed as bool, they are the mask without a copy
        mask = np.unpackbits(np.frombuffer(state.plan_feasible, dtype=np.uint8),
                             count=self.candidates).view(bool)
        rows = self.plans.setdefault(state.id, {})
        slot, row = self.slot(state.plan_t_s), PlanRow(mask, state.plan_index, state.plan_ok,
                                                       state.plan_feasible)
        # The rows are kept in slot order (a row for an earlier slot than the newest is sorted
        # in), so the rows older than the history are the first ones: dropped from the front,
        # not by a pass over the ~40 kept (every state of every member carries a row).
        if rows and slot not in rows and slot < next(reversed(rows)):
            rows[slot] = row
            ordered = sorted(rows.items())
            rows.clear()
            rows.update(ordered)
        else:
            rows[slot] = row
        oldest = self.slot(state.plan_t_s - self.history_s)
        while (first := next(iter(rows))) < oldest:  # ends at ``slot`` at the latest
            del rows[first]

    def slot(self, time_s: float) -> int:
        """The snapshot slot of a snapshot time (times are multiples of the period)."""
        return int(round(time_s / self.period_s))

    def plan(self, vehicle: int, time_s: float) -> PlanRow | None:
        """Member ``vehicle``'s shared plan row for the snapshot of ``time_s``, if heard."""
        return self.plans.get(vehicle, {}).get(self.slot(time_s))

    def add_obstacle(self, track: ObstacleTrack, now_s: float, fleet: str | None = None) -> Added:
        """Keep ``track`` as tracked by ``fleet`` (default: our own; obstacle ids are per fleet)."""
        if track.t_meas_s > now_s + FUTURE_TOLERANCE_S:
            return self._refuse(Added.FROM_FUTURE)
        if track.radius_m <= 0:
            return self._refuse(Added.BAD_RADIUS)
        fleet = self.fleet if fleet is None else fleet
        key = f"{fleet}/{track.id}"
        history = self.obstacles.get(key)
        if history is not None and history.holds_newest(track):
            self.taken = track
            return Added.DUPLICATE
        if history is not None and history.times and \
                abs(track.t_meas_s - history.times[-1]) < OBSTACLE_MIN_INTERVAL_S:
            if track.t_meas_s == history.times[-1]:  # one measurement published twice (two
                self.taken = track                   # receivers of one ADS-B broadcast)
                return Added.DUPLICATE
            return self._refuse(Added.TOO_SOON)
        if (why := self.plausible.check(track, fleet)) is not None:
            return self._refuse(Added.IMPLAUSIBLE, why)
        self.taken = track
        if history is None:
            history = self.obstacles[key] = _History()
        added = _added(history.add(track.t_meas_s, track, self.history_s))
        if added:
            _forget_from(self._snapshots, track.t_meas_s)
        return added

    def _refuse(self, why: Added, detail: str = "") -> Added:
        self.refused += 1
        self.refused_why = detail or why.value
        return why

    def snapshot_time(self, now_s: float) -> float:
        return math.floor((now_s - self.snapshot_lag_s) / self.period_s) * self.period_s

    def snapshot(self, time_s: float) -> Snapshot:
        """Every member's state as of ``time_s``: the same in every process that got the same
        messages. Non-members and members not flying the formation come back as ``others``.
        Kept (see ``_snapshots``): callers must not write into its arrays."""
        snap = self._snapshots.get(time_s)
        if snap is None:
            snap = self._snapshots[time_s] = self._snapshot(time_s)
            _bound(self._snapshots)
        return snap

    def _snapshot(self, time_s: float) -> Snapshot:
        ids, rows, missing, others = [], [], [], []
        for (fleet, vid), history in self.vehicles.items():
            state = history.at(time_s)
            age = time_s - state.t_meas_s if state else math.inf
            member = state is not None and self.is_member(state, fleet)
            if member and age <= self.usable_age_s and state.status in FORMATION_STATUSES:
                rows.append((state, age))
            elif age <= self.usable_age_s:
                others.append((state.position_ned_m, state.velocity_ned_mps, 0.0, age, True))
            elif age <= self.forget_s:
                if member and age <= self.staleness_s:
                    missing.append(vid)
                others.append(self._silent(state, age))
        rows.sort(key=lambda row: row[0].index)
        ids = [s.id for s, _ in rows]
        state = FormationState(
            np.array([s.position_ned_m for s, _ in rows], dtype=float).reshape(-1, 3),
            np.array([s.velocity_ned_mps for s, _ in rows], dtype=float).reshape(-1, 3),
            np.array([s.target_ned_m for s, _ in rows], dtype=float).reshape(-1, 3),
            np.array([a for _, a in rows], dtype=float),
            np.array([s.accel_ned_mps2 for s, _ in rows], dtype=float).reshape(-1, 3))
        return Snapshot(time_s, ids, state, sorted(missing), _spheres(others),
                        self.obstacles_at(time_s))

    def neighbours(self, now_s: float, members: bool = True, own_id: int | None = None) -> Spheres:
        """Every other member's (``members``; else every non-member's) newest state, aged
        (radius 0); silent ones braking to a stop, not cooperative. ``own_id``: the deciding
        vehicle (default: the view's own; a view shared by daemons serves each its own)."""
        me = (self.fleet, self.own_id if own_id is None else own_id)
        latest = [(h.items[-1], now_s - h.times[-1]) for (fleet, vid), h in self.vehicles.items()
                  if h.times and (fleet, vid) != me
                  and self.is_member(h.items[-1], fleet) == members]
        return _spheres([(s.position_ned_m, s.velocity_ned_mps, 0.0, age, True)
                         if age <= self.usable_age_s else self._silent(s, age)
                         for s, age in latest if age <= self.forget_s])

    def _silent(self, state: VehicleState, age_s: float) -> tuple[Any, Any, float, float, bool]:
        # Plain floats: the same operations as on numpy 3-vectors, a tenth of the cost (every
        # silent vehicle, every tick).
        stop = tuple(p + v * abs(v) / (2.0 * b) for p, v, b in
                     zip(state.position_ned_m, state.velocity_ned_mps, self._brake))
        return stop, (0.0, 0.0, 0.0), 0.0, min(age_s, SILENT_GROWTH_CAP_S), False

    def obstacles_at(self, time_s: float) -> Spheres:
        """Every obstacle's newest track measured by ``time_s``, aged to ``time_s``.

        A track that falls silent (tracker or bus lost) is kept until ``forget_s``, not
        dropped at ``staleness_s``: an obstacle does not vanish because we stopped hearing of
        it. The core predicts it from its last track by its age, with the radius growing by
        ``radius_growth_mps`` per second of age."""
        rows = []
        for history in self.obstacles.values():
            track = history.at(time_s)
            if track is not None and time_s - track.t_meas_s <= self.forget_s:
                rows.append((track.centre_ned_m, track.velocity_ned_mps, track.radius_m,
                             time_s - track.t_meas_s, False))
        return _spheres(rows)


#: Snapshots kept per view: the times of the last few ticks.
KEPT_TIMES = 4


def _forget_from(kept: dict[float, Any], t_meas_s: float) -> None:
    """Drop what was built for a time at or after a newly added measurement."""
    for time_s in [t for t in kept if t >= t_meas_s]:
        del kept[time_s]


def _bound(kept: dict[float, Any]) -> None:
    while len(kept) > KEPT_TIMES:
        del kept[next(iter(kept))]


def _added(new: bool) -> Added:
    return Added.ADDED if new else Added.DUPLICATE


def _spheres(rows: list[tuple[Any, Any, float, float, bool]]) -> Spheres:
    """Rows of (centre, velocity, radius, age, cooperative) as one :class:`Spheres`."""
    if not rows:
        return Spheres.empty()
    return Spheres(np.array([r[0] for r in rows], dtype=float),
                   np.array([r[1] for r in rows], dtype=float),
                   np.array([r[2] for r in rows], dtype=float),
                   np.array([r[3] for r in rows], dtype=float),
                   np.array([r[4] for r in rows], dtype=bool))
