"""Shared plan rows: each member evaluates only its own row of a snapshot and shares it.

Why: :func:`companion.avoidance.plan_formation` on its own evaluates every member's candidates
against every cone, so a formation of M members costs M evaluations in each of its M
processes (M² on the machine). Instead, each member evaluates its own row (its feasible set,
1331 bits, and its own choice) on the snapshot one *lead* ahead of the one the formation
decides on now, and publishes it in its state. When that snapshot's turn comes, every member
has every row and combines them (:func:`companion.avoidance.plan_formation` with the rows:
the target costs only, no cones). So each tick costs a member two evaluations (its row ahead,
and its confirmation on its fresh state), not M + 1, and no negotiation round is needed: the
rows are published a lead before they are used, and each member combines the same rows in
the same order.

The lead is half the snapshot lag, in whole periods (``lag 0.1 s`` at 20 Hz: one period). A
row is computed on the snapshot as the member heard it ``lag - lead`` after the snapshot time,
so it may miss a state that was very late; that costs nothing in agreement (every member uses
the row as published) and the fresh confirmation keeps each member safe. A row not received in
time (lost, late) is computed by each member that lacks it, from its own snapshot: the same
result whenever the snapshot is the same, which is the consensus's premise anyway (and once
per process for a snapshot: :meth:`Combinations.rows`).

The combination is the same for every member of a formation that holds the same snapshot and
rows. Daemons flying in one process (:mod:`companion.pack`) share a :class:`Combinations`: the
first member to combine a snapshot's rows keeps the result under a digest of everything it was
computed from (the avoidance parameters, the strategy, the snapshot's states, the rows, the
obstacles), and a member whose inputs have the same digest takes it instead of computing it
again. Each member still builds its own snapshot from its own view and confirms its own row on
its own fresh state; inputs that differ in any bit (a state heard late, another view) are a
different digest and are combined on their own. The daemons of a process also evaluate their
own rows of a snapshot in one batch (:meth:`Combinations.rows`): the rows of a batch are the
same bits as rows evaluated alone, and the batch costs little more than one row.
"""

from __future__ import annotations

import hashlib
import math
import struct
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from .avoidance import Decision, MemberRow, Planner, Spheres, Strategy, member_rows, plan_formation
from .fleetview import FleetView, PlanRow, Snapshot

__all__ = ["Combinations", "plan_lead_s", "own_row", "decide_shared", "pack"]


def plan_lead_s(snapshot_lag_s: float, period_s: float) -> float:
    """How far ahead of the decided snapshot a member evaluates its row (0: no sharing)."""
    return math.floor(snapshot_lag_s / (2.0 * period_s) + 1e-9) * period_s


def pack(feasible: np.ndarray) -> bytes:
    """A feasible set as bits (``numpy.packbits``, big-endian bit order): 167 bytes for 1331;
    :class:`companion.fleetview.FleetView` unpacks what it receives."""
    return np.packbits(np.asarray(feasible, dtype=bool)).tobytes()


def own_row(planner: Planner, snap: Snapshot, own_id: int, obstacles: Spheres,
            strategy: Strategy, shared: Combinations | None = None,
            mates: Iterable[int] = ()) -> PlanRow | None:
    """The member's own row of ``snap`` (None when it is not in it or a member is missing: the
    formation will not decide on that snapshot as it stands). With ``shared``, the rows of
    ``mates`` (members flying in this process) are evaluated with it in one batch, and each
    mate takes its row from there (:meth:`Combinations.rows`)."""
    if snap.missing or own_id not in snap.ids:
        return None
    i = snap.ids.index(own_id)
    if shared is None:
        return _rows(planner, snap, [i], obstacles, strategy)[0]
    return shared.rows(planner, snap, [i], obstacles, strategy,
                       also=[snap.ids.index(v) for v in mates if v in snap.ids])[0]


def _rows(planner: Planner, snap: Snapshot, rows: list[int], obstacles: Spheres,
          strategy: Strategy) -> list[PlanRow]:
    """Members ``rows``' rows of ``snap``, evaluated here in one batch (own rows, or rows not
    heard in time)."""
    return [PlanRow(feasible, index, ok, pack(feasible)) for feasible, index, ok in
            member_rows(planner, snap.state, rows, obstacles, strategy)]


def decide_shared(planner: Planner, view: FleetView | None, snap: Snapshot, obstacles: Spheres,
                  strategy: Strategy, shared: Combinations | None = None
                  ) -> tuple[list[Decision], int]:
    """Every member's decision on ``snap`` from the rows shared in ``view``; rows not heard
    (all, with no view: no sharing) are computed here. Returns the decisions and how many
    rows were not heard (computed here, or by the member of this process whose combination of
    the same inputs ``shared`` kept)."""
    heard = [view.plan(vid, snap.time_s) if view is not None else None for vid in snap.ids]
    key = None if shared is None else _digest(
        shared.snapshot_part(planner, snap, obstacles, strategy), heard)
    result = shared.get(key) if shared is not None else None
    if result is None:
        result = _combine(planner, snap, heard, obstacles, strategy, shared)
        if shared is not None:
            shared.put(key, result)
    return result


def _combine(planner: Planner, snap: Snapshot, heard: list[PlanRow | None], obstacles: Spheres,
             strategy: Strategy, shared: Combinations | None) -> tuple[list[Decision], int]:
    missing = [i for i, row in enumerate(heard) if row is None]
    evaluated = dict(zip(missing, (shared.rows if shared is not None else _rows)(
        planner, snap, missing, obstacles, strategy))) if missing else {}
    rows = [evaluated[i] if row is None else row for i, row in enumerate(heard)]
    decisions = plan_formation(planner, snap.state, obstacles, strategy,
                               rows=[MemberRow(r.feasible, r.index, r.ok) for r in rows])
    return decisions, len(missing)


def _digest(snap_part: hashlib.blake2b, heard: list[PlanRow | None]) -> bytes:
    """Everything a combination depends on, bit for bit: ``snap_part``
    (:meth:`Combinations.snapshot_part`), then each row as it was shared (the packed mask, 167
    bytes, not the 1331 booleans; its choice)."""
    h = snap_part.copy()
    h.update(b"".join(b"?" if row is None else row.packed + _ROW.pack(row.index, row.ok)
                      for row in heard))
    return h.digest()


def _snapshot_part(planner: Planner, snap: Snapshot, obstacles: Spheres,
                   strategy: Strategy) -> hashlib.blake2b:
    """The digest's part that does not depend on the rows: the parameters (as
    :attr:`Planner.params_repr`), the strategy, the snapshot's states, the obstacles."""
    h = hashlib.blake2b(planner.params_repr, digest_size=20)
    h.update(repr((strategy, snap.time_s, snap.ids)).encode())
    s = snap.state
    for array in (s.position_ned_m, s.velocity_ned_mps, s.target_ned_m, s.age_s, s.accel_ned_mps2,
                  obstacles.centre_ned_m, obstacles.velocity_ned_mps, obstacles.radius_m,
                  obstacles.age_s, obstacles.cooperative):
        h.update(b"-" if array is None else np.ascontiguousarray(array).tobytes())
        h.update(b"|")
    return h


_ROW = struct.Struct("<i?")


@dataclass
class _Inputs:
    """A snapshot and what it avoids, held with what a process computed from them once."""

    snap: Snapshot
    obstacles: Spheres
    rows: dict[int, PlanRow] = field(default_factory=dict)
    part: hashlib.blake2b | None = None


class Combinations:
    """The combinations the members of one process computed lately, by the digest of their
    inputs (the newest ``keep``; a formation combines one snapshot per tick)."""

    def __init__(self, keep: int = 8) -> None:
        self.keep = keep
        #: Combinations taken from another member / computed (for benchmarks and tests).
        self.hits = self.misses = 0
        #: Rows evaluated here (own rows and rows not heard) / taken from a mate's evaluation.
        self.rows_evaluated = self.rows_reused = 0
        self._kept: OrderedDict[bytes, tuple[list[Decision], int]] = OrderedDict()
        self._inputs: OrderedDict[tuple[bytes, int, int, str], _Inputs] = OrderedDict()

    def _entry(self, planner: Planner, snap: Snapshot, obstacles: Spheres,
               strategy: Strategy) -> _Inputs:
        """What this process computed for ``snap`` and ``obstacles``, kept by the parameters
        and by the identity of the two: the entry holds both, so their ids cannot be reused
        while it is kept, and they are never written into, so the same objects are the same
        inputs."""
        key = (planner.params_repr, id(snap), id(obstacles), strategy)
        entry = self._inputs.get(key)
        if entry is None:
            entry = self._inputs[key] = _Inputs(snap, obstacles)
            while len(self._inputs) > 4 * self.keep:
                self._inputs.popitem(last=False)
        return entry

    def rows(self, planner: Planner, snap: Snapshot, rows: list[int], obstacles: Spheres,
             strategy: Strategy, also: list[int] | None = None) -> list[PlanRow]:
        """Members ``rows``' rows of ``snap``, each evaluated once per process: those not kept
        yet in one batch, with the rows of ``also`` not kept yet (kept, not returned).

        Why: the daemons of a process tick one after another, each evaluating its own row of
        the same snapshot; a batch pays the Python around one evaluation once (16 rows at 32
        members: ~1.2 times one row), so the first to plan evaluates its mates' rows too
        (:func:`own_row`). And under load rows arrive while the daemons tick, so each combines
        another set of heard rows (another digest) and, without this, each evaluated the same
        missing rows again."""
        kept = self._entry(planner, snap, obstacles, strategy).rows
        todo = [i for i in rows if i not in kept]
        self.rows_reused += len(rows) - len(todo)
        if todo:
            todo += [i for i in also or () if i not in todo and i not in kept]
            self.rows_evaluated += len(todo)
            kept.update(zip(todo, _rows(planner, snap, todo, obstacles, strategy)))
        return [kept[i] for i in rows]

    def snapshot_part(self, planner: Planner, snap: Snapshot, obstacles: Spheres,
                      strategy: Strategy) -> hashlib.blake2b:
        """The digest of a snapshot and obstacles before the rows, hashed once per process
        (every daemon of a process combines the same snapshot every tick, each with the rows
        it heard)."""
        entry = self._entry(planner, snap, obstacles, strategy)
        if entry.part is None:
            entry.part = _snapshot_part(planner, snap, obstacles, strategy)
        return entry.part

    def get(self, key: bytes) -> tuple[list[Decision], int] | None:
        result = self._kept.get(key)
        self.hits += result is not None
        self.misses += result is None
        return result

    def put(self, key: bytes, result: tuple[list[Decision], int]) -> None:
        self._kept[key] = result
        while len(self._kept) > self.keep:
            self._kept.popitem(last=False)
