"""Formation keeping (§2.3, §2.4): one common acceleration from one snapshot, then each
member's confirmation on its own fresh state.

Every process of a formation plans on the same snapshot (every member's state at one common
time, in one member order) and so reaches the same common acceleration without a negotiation
round; each member then checks the result against its own fresh state with :func:`confirm`.
A formation's plan needs every member's feasible set on the snapshot (its *row*): the rows are
evaluated here (:func:`plan_formation` alone), or each member evaluates its own
(:func:`member_rows`), shares it, and every member combines the rows it holds
(:func:`plan_formation` with ``rows``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ._planner import Evaluation, Planner, _Pairs
from ._splitting import split_groups
from ._types import Decision, FormationState, MemberRow, Part, Spheres, Strategy, Vec

__all__ = ["confirm", "fleet_step", "member_rows", "plan_formation"]


def plan_formation(planner: Planner, members: FormationState, obstacles: Spheres,
                   strategy: Strategy, rows: Sequence[MemberRow] | None = None
                   ) -> list[Decision]:
    """Decisions for every member of a formation on the snapshot ``members``, deterministically.

    ``obstacles`` may hold other vehicles (``cooperative``). ``rows``: every member's row of
    this snapshot (:func:`member_rows`, in member order), as the members shared them; then only
    the target costs (no cones) are computed here, a fraction of one member's evaluation, and
    the decisions' times to collision are not known (inf; :func:`confirm` computes them).
    ``None``: every member's row is evaluated here. The common accelerations, groups and parts
    are the same either way on the same rows.
    """
    pos, vel = _extrapolated(planner, members)
    m = len(pos)
    if rows is None:
        labels = _labels(m, strategy)
        spheres, visible = planner.scene(pos, vel, labels, _members_as_seen(planner, members, pos,
                                                                            vel),
                                         labels, np.arange(m), obstacles)
        ev = planner.evaluate(pos, vel, members.target_ned_m, spheres, visible)
        choice = planner.choose(ev)
    else:
        _, cost = planner.limits_and_cost(pos, vel, np.asarray(members.target_ned_m,
                                                               dtype=float).reshape(-1, 3))
        feasible = np.asarray([r.feasible for r in rows], dtype=bool).reshape(m, -1)
        ev = Evaluation(feasible, feasible, cost, pos, vel,
                        _Pairs(np.zeros(0, np.intp), np.zeros((0, 3)), np.zeros((0, 3)),
                               np.zeros(0), np.zeros(0, bool)), np.zeros(m + 1, dtype=np.intp),
                        feasible.sum(axis=1))
        choice = (np.array([r.index for r in rows], dtype=np.intp),
                  np.array([r.ok for r in rows]))
    return _plan_evaluated(planner, ev, np.arange(m), choice, members, pos, vel, obstacles,
                           strategy)


def member_rows(planner: Planner, members: FormationState, which: Sequence[int],
                obstacles: Spheres, strategy: Strategy = "keep") -> list[MemberRow]:
    """Members ``which``' rows of the snapshot ``members``, in one batch: each its feasible set
    (K booleans) and its own choice, what it shares with the others for :func:`plan_formation`.

    The rows of a batch are independent, so a row is the same bits whether evaluated alone
    (``which=[i]``) or with others; a batch pays the Python around one evaluation once (16
    rows at 32 members: ~1.2 times one row).
    """
    pos, vel = _extrapolated(planner, members)
    labels = _labels(len(pos), strategy)
    r = np.asarray(which, dtype=np.intp)
    spheres, visible = planner.scene(pos[r], vel[r], labels[r],
                                     _members_as_seen(planner, members, pos, vel), labels, r,
                                     obstacles)
    ev = planner.evaluate(pos[r], vel[r], members.target_ned_m[r], spheres, visible)
    index, ok = planner.choose(ev)
    return [MemberRow(ev.feasible[j], int(index[j]), bool(ok[j])) for j in range(len(r))]


def confirm(planner: Planner, decision: Decision, members: FormationState, i: int,
            position: Vec, velocity: Vec, obstacles: Spheres,
            strategy: Strategy = "keep") -> Decision:
    """Member ``i``'s own decision from the formation's (:func:`plan_formation`), with its
    fresh state.

    The snapshot the formation decided on is a little old. A member flying alone decides again
    on its fresh state. A member of a group keeps the common acceleration while it is feasible
    for it now, nudged toward its slot (``shape_gain``) by the feasible candidate nearest to
    the common acceleration plus the correction; if the common acceleration is not feasible
    now, it avoids on its own (``formation_broken``) rather than follow the formation into a
    cone.
    """
    pos, vel = _extrapolated(planner, members)
    labels = _labels(len(pos), strategy)
    spheres, visible = planner.scene(np.asarray(position, dtype=float)[None], velocity,
                                     labels[i:i + 1], _members_as_seen(planner, members, pos, vel),
                                     labels, np.array([i]), obstacles)
    ev = planner.evaluate(position, velocity, members.target_ned_m[i], spheres, visible)
    index, ok = planner.choose(ev)
    return _confirm_evaluated(planner, decision, ev, 0, (int(index[0]), bool(ok[0])), members,
                              pos, vel, i)


def fleet_step(planner: Planner, snapshot: FormationState, position_ned_m: Vec,
               velocity_ned_mps: Vec, formation: NDArray[np.intp], obstacles: Spheres,
               strategy: Strategy) -> list[Decision]:
    """Every vehicle's decision for one step of a whole fleet in one process, batched: what
    the offline simulator flies.

    ``snapshot``: every vehicle's state as the others see it (older by its ``age_s``);
    ``position_ned_m``, ``velocity_ned_mps`` (V, 3): each vehicle's own state now;
    ``formation`` (V,): each vehicle's formation label. Each vehicle is evaluated once on its
    fresh state, and the members of formations once more on the snapshot when it is older.
    Each formation then plans as :func:`plan_formation` on its evaluated rows and each member
    confirms as :func:`confirm` on its fresh row; a vehicle alone (or every vehicle,
    ``independent``) takes its fresh choice. Other formations' vehicles are cooperative cones.
    """
    own_pos, own_vel, labels = position_ned_m, velocity_ned_mps, formation
    m = len(own_pos)
    seen_pos, seen_vel = _extrapolated(planner, snapshot)
    seen = _members_as_seen(planner, snapshot, seen_pos, seen_vel)
    spheres, visible = planner.scene(own_pos, own_vel, labels, seen, labels, np.arange(m),
                                     obstacles)
    fresh = planner.evaluate(own_pos, own_vel, snapshot.target_ned_m, spheres, visible)
    fresh_choice = planner.choose(fresh)
    if strategy == "independent" or len(np.unique(labels)) == m:  # every vehicle alone
        chosen, ok = fresh_choice[0].tolist(), fresh_choice[1].tolist()
        return [planner.decision(fresh, i, chosen[i], ok[i], group=i) for i in range(m)]
    formations = _formations(labels)
    groups = [f for f in formations if len(f) > 1]
    snap_eval, snap_choice = fresh, fresh_choice
    if groups and np.any(snapshot.age_s > 0.0):
        members = np.concatenate(groups)
        spheres, visible = planner.scene(seen_pos[members], seen_vel[members], labels[members],
                                         seen, labels, members, obstacles)
        sub = planner.evaluate(seen_pos[members], seen_vel[members],
                               snapshot.target_ned_m[members], spheres, visible)
        snap_eval, snap_choice = sub, planner.choose(sub)
        where = {int(v): i for i, v in enumerate(members)}
    else:
        where = {i: i for i in range(m)}
    accel = (np.zeros_like(snapshot.velocity_ned_mps) if snapshot.accel_ned_mps2 is None
             else snapshot.accel_ned_mps2)
    out: dict[int, Decision] = {}
    for f in formations:
        if len(f) == 1:
            for i in f:
                out[int(i)] = planner.decision(fresh, int(i), int(fresh_choice[0][i]),
                                               bool(fresh_choice[1][i]), group=int(i))
            continue
        state = FormationState(snapshot.position_ned_m[f], snapshot.velocity_ned_mps[f],
                               snapshot.target_ned_m[f], snapshot.age_s[f], accel[f])
        rows = np.array([where[int(i)] for i in f])
        decided = _plan_evaluated(planner, snap_eval, rows, snap_choice, state, seen_pos[f],
                                  seen_vel[f], obstacles, strategy)
        for j, i in enumerate(f):
            own = (int(fresh_choice[0][i]), bool(fresh_choice[1][i]))
            out[int(i)] = _confirm_evaluated(planner, decided[j], fresh, int(i), own, state,
                                             seen_pos[f], seen_vel[f], j)
    return [out[i] for i in range(m)]


def _formations(labels: NDArray[np.intp]) -> list[NDArray[np.intp]]:
    """Each formation's vehicles (ascending), formations by label: ``flatnonzero(labels == f)``
    for each ``f`` in ``unique(labels)``, by one stable sort (V vehicles alone: not V²)."""
    if len(labels) == 0:
        return []
    order = np.argsort(labels, kind="stable")
    cuts = np.flatnonzero(np.diff(labels[order])) + 1
    return np.split(order, cuts)


def _extrapolated(planner: Planner, members: FormationState) -> tuple[Vec, Vec]:
    """The members' states moved forward by their ages at their last accelerations."""
    pos, vel = members.position_ned_m, members.velocity_ned_mps
    if not planner.params.extrapolate:
        return pos, vel
    age = members.age_s[:, None]
    accel = np.zeros_like(vel) if members.accel_ned_mps2 is None else members.accel_ned_mps2
    return pos + vel * age + 0.5 * accel * age * age, vel + accel * age


def _labels(count: int, strategy: Strategy) -> NDArray[np.intp]:
    """One formation for all members; with ``independent`` each member is its own."""
    return np.arange(count) if strategy == "independent" else np.zeros(count, dtype=np.intp)


def _members_as_seen(planner: Planner, members: FormationState, pos: Vec, vel: Vec) -> Spheres:
    """The members, already extrapolated (age 0); their age still grows the radius."""
    return Spheres(pos, vel, planner.params.radius_growth_mps * members.age_s, np.zeros(len(pos)))


def _plan_evaluated(planner: Planner, ev: Evaluation, rows: NDArray[np.intp],
                    choice: tuple[NDArray[np.intp], NDArray[np.bool_]], members: FormationState,
                    pos: Vec, vel: Vec, obstacles: Spheres, strategy: Strategy) -> list[Decision]:
    """:func:`plan_formation` from an evaluation already made: member i is row ``rows[i]`` of ``ev``
    (so that :func:`fleet_step` evaluates every vehicle of every formation in one batch);
    ``choice`` is :meth:`Planner.choose` of ``ev``; ``pos``, ``vel`` the members' extrapolated
    states."""
    m = len(rows)
    own = [(int(choice[0][r]), bool(choice[1][r])) for r in rows]
    if strategy == "independent" or m == 1:
        return [planner.decision(ev, int(r), k, ok, group=i)
                for i, (r, (k, ok)) in enumerate(zip(rows, own))]

    parts = [Part.NONE] * m
    groups: list[list[int]] = [list(range(m))]
    # Near the goal the formation dissolves so that every member settles into its own slot.
    goal_m = np.linalg.norm(pos.mean(axis=0) - members.target_ned_m.mean(axis=0))
    if goal_m < planner.params.formation_release_m:
        groups = [[i] for i in range(m)]
    elif strategy == "split":
        groups, parts = split_groups(planner, pos, vel, [k for k, _ in own], obstacles)
    decided: dict[int, Decision] = {}
    for group in (g for g in groups if g):
        common = _common(ev, rows, group, own) if len(group) > 1 else None
        for i in group:
            k, ok = own[i] if common is None else (common, True)
            # No common acceleration for a group of several: each member avoids on its own.
            decided[i] = planner.decision(
                ev, int(rows[i]), k, ok, group=min(group), part=parts[i],
                formation_broken=common is None and len(group) > 1,
                group_size=1 if common is None else len(group))
    return [decided[i] for i in range(m)]


def _confirm_evaluated(planner: Planner, decision: Decision, ev: Evaluation, row: int,
                       own: tuple[int, bool], members: FormationState, pos: Vec, vel: Vec,
                       i: int) -> Decision:
    """:func:`confirm` from an evaluation of the member's fresh state already made (row
    ``row`` of ``ev``, its own choice ``own``); ``pos``, ``vel``: the snapshot extrapolated."""
    if decision.group_size > 1:
        feasible, cost = ev.feasible[row], ev.cost[row]
        common = planner.index_of(decision.accel_ned_mps2)
        if common is not None and feasible[common]:
            wanted = decision.accel_ned_mps2
            if decision.group_size == len(pos):  # the slots are the whole formation's
                wanted = wanted + _slot_correction(planner.params.shape_gain, members, pos, vel, i,
                                                   ev.position[row], ev.velocity[row])
            k = planner.nearest_feasible(feasible, wanted, cost)
            k = common if k < 0 else k  # wanted not finite: the common acceleration itself
            return planner.decision(ev, row, k, True, group=decision.group, part=decision.part,
                                    group_size=decision.group_size)
    return planner.decision(ev, row, own[0], own[1], group=decision.group, part=decision.part,
                            formation_broken=decision.group_size > 1 or decision.formation_broken)


def _slot_correction(gain: float, members: FormationState, pos: Vec, vel: Vec, i: int,
                     position: Vec, velocity: Vec) -> Vec:
    """Critically damped pull toward member ``i``'s slot relative to the formation's centre.

    A common acceleration keeps every shape error the formation has; this restores the shape.
    """
    if gain == 0.0:
        return np.zeros(3)
    slot = members.target_ned_m[i] - members.target_ned_m.mean(axis=0)
    pull: Vec = (gain * (pos.mean(axis=0) + slot - position)
                 + 2.0 * np.sqrt(gain) * (vel.mean(axis=0) - velocity))
    return pull


def _common(ev: Evaluation, rows: NDArray[np.intp], group: list[int],
            own: list[tuple[int, bool]]) -> int | None:
    """Formation keeping inside one group: the one common acceleration of all its members
    (None: there is none, and each avoids on its own)."""
    everyone = np.logical_and.reduce(ev.feasible[rows[group]], axis=0)
    total_cost = ev.cost[rows[group]].sum(axis=0)
    # The paper's rule: the common acceleration is one of the members' own best ones.
    proposals = sorted({own[i][0] for i in group if own[i][1]})
    accepted = [k for k in proposals if everyone[k]]
    if accepted:
        return min(accepted, key=lambda k: (total_cost[k], k))
    if everyone.any():  # fallback: the best of the whole grid that every member accepts
        return int(np.lexsort((np.arange(len(total_cost)),
                               np.where(everyone, total_cost, np.inf)))[0])
    return None

