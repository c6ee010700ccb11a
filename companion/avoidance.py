"""The avoidance core: 3-D velocity obstacles and acceleration selection (Wang & Hu).

Pure numpy, no I/O, no clocks: arrays in, :class:`Decision` out. The companion daemon, the
MAVLink emulator's scenario runner and the offline simulator all call this module; nothing
re-implements it. All vectors are local NED (north, east, down) in metres, m/s and m/s².

The algorithm, in the order the paper gives it:

1. **Collision cone (Eq. 2.6).** A relative velocity ``v = v_u - v_o`` is inside the cone of a
   sphere (centre offset ``l = p_o - p_u``, radius ``r``) when it closes on it (``v·l > 0``) and
   the line it draws passes nearer than ``r`` to the centre. Squared and free of division:
   ``(v·l)² > |v|² (|l|² - r²)``. The same test holds when already inside the sphere (every
   closing velocity is in the cone, every receding one is out).
2. **Acceleration set A_u.** The box ``[-a_max, a_max]`` per axis sampled on a regular grid
   (``accel_samples_per_axis`` per axis), plus zero.
3. **Selection (Eqs. 2.7-2.9).** Next velocities ``v' = v + a·Δt``; feasible when outside every
   cone and ``v_min <= |v'| <= v_max``; next positions by the trapezoid rule
   ``p' = p + (v + v')/2 · Δt``; choose the feasible acceleration whose next position is nearest
   the target. Ties break on the smaller ``|a|``, then on the grid index, so the result is
   deterministic.
4. **No feasible acceleration.** Never an exception: the least-bad acceleration is the one that
   maximises the smallest time to collision over all cones (speed-limit violations and target
   distance break ties), and the decision says ``feasible=False``.
5. **Formation keeping (§2.3).** Every member computes its best acceleration; the formation flies
   the one of those that keeps *every* member feasible (least total target distance wins).
   Fallback when none does: the best acceleration of the whole grid that every member accepts;
   when the members' feasible sets do not intersect, each member avoids on its own (flagged by
   ``formation_broken``), never no avoidance.
6. **Formation splitting (§2.3, Table 1).** Members are grouped by the part (I-IV) of the engaged
   obstacle they pass through, then each group keeps formation as in 5. See :func:`split_part`
   for the reconstruction of the missing Table 1.
7. **Avoidance inside the formation (§2.4).** A neighbour nearer than ``d_th`` is one more
   sphere of radius ``d_safe`` moving with the neighbour's velocity.

Beyond the paper, each a switch in :class:`AvoidanceParams`: a time horizon on the cone
(``horizon_s``), radius inflation for sensing error and for the age of an observation
(``radius_margin_m``, ``radius_growth_mps``), extrapolation of observations by their age
(:func:`extrapolate`), a braking-aware target point (``target_point="stopping"``), a pull back
to the formation's slots (``shape_gain``) and the formation's release near its goal
(``formation_release_m``).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]
Strategy = Literal["keep", "split", "independent"]


@dataclass(frozen=True, slots=True)
class AvoidanceParams:
    """Limits and switches of the algorithm; one object per vehicle (they may differ)."""

    v_min_mps: float = 0.0
    v_max_mps: float = 20.0
    accel_max_mps2: tuple[float, float, float] = (3.0, 3.0, 3.0)
    accel_samples_per_axis: int = 11
    detection_range_m: float = 500.0
    d_safe_m: float = 1.0
    d_th_m: float = 4.0
    decision_dt_s: float = 0.1
    #: Collisions predicted later than this are ignored (``None``: the paper's infinite cone).
    horizon_s: float | None = None
    #: Added to every radius: sensing error and the vehicle's own size.
    radius_margin_m: float = 0.0
    #: Added to a radius per second of observation age: how far an unseen object may stray.
    radius_growth_mps: float = 0.0
    #: ``"paper"``: distance of the next position to the target (Eq. 2.9). ``"stopping"``: of the
    #: point where the vehicle would stop, braking at full deceleration on each axis from the
    #: next state, which arrives without overshooting the target.
    target_point: Literal["paper", "stopping"] = "stopping"
    #: Dead-reckon observations forward by their age before testing the cones.
    extrapolate: bool = True
    #: When the formation's centre is this near the centre of its targets, the members leave the
    #: formation and settle into their slots alone, so a shape a detour has bent still ends right.
    formation_release_m: float = 10.0
    #: Beyond the paper: 1/s² gain pulling each member back to its slot while the whole
    #: formation keeps one acceleration (0: the paper's pure common acceleration, which keeps
    #: every shape error a detour made; measured in benchmarks/sweep_defaults.py).
    shape_gain: float = 2.0

    def __post_init__(self) -> None:
        problems = []
        if not 0.0 <= self.v_min_mps <= self.v_max_mps:
            problems.append(f"need 0 <= v_min ({self.v_min_mps}) <= v_max ({self.v_max_mps})")
        if len(self.accel_max_mps2) != 3 or min(self.accel_max_mps2) <= 0.0:
            problems.append(f"accel_max must be three positive numbers, got {self.accel_max_mps2}")
        if self.accel_samples_per_axis < 2:
            problems.append("accel_samples_per_axis must be >= 2")
        if not 0.0 < self.d_safe_m < self.d_th_m:
            problems.append(f"need 0 < d_safe ({self.d_safe_m}) < d_th ({self.d_th_m})")
        if self.decision_dt_s <= 0.0 or self.detection_range_m <= 0.0:
            problems.append("decision_dt_s and detection_range_m must be positive")
        if self.horizon_s is not None and self.horizon_s <= 0.0:
            problems.append("horizon_s must be positive or None")
        if min(self.radius_margin_m, self.radius_growth_mps, self.shape_gain) < 0.0:
            problems.append("radius_margin_m, radius_growth_mps and shape_gain must be >= 0")
        if self.target_point not in ("paper", "stopping"):
            problems.append(f"target_point must be 'paper' or 'stopping', got {self.target_point!r}")
        values = (self.v_min_mps, self.v_max_mps, self.decision_dt_s, self.detection_range_m,
                  self.d_safe_m, self.d_th_m, self.radius_margin_m, self.radius_growth_mps,
                  *self.accel_max_mps2)
        if not all(np.isfinite(values)):
            problems.append("every limit must be a finite number")
        if problems:
            raise ValueError("invalid avoidance parameters: " + "; ".join(problems))


@dataclass(frozen=True, slots=True)
class Spheres:
    """Spherical objects to avoid, in local NED: obstacles, or neighbours as obstacles.

    ``age_s`` is how old each observation is when the decision is made; :func:`extrapolate`
    uses it. Arrays are float64: centre (N, 3), velocity (N, 3), radius (N,), age (N,).
    """

    centre_ned_m: Vec
    velocity_ned_mps: Vec
    radius_m: Vec
    #: ``None``: observed just now (all zero).
    age_s: Vec = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        n = len(self.radius_m)
        if self.age_s is None:
            object.__setattr__(self, "age_s", np.zeros(n))
        if (self.centre_ned_m.shape != (n, 3) or self.velocity_ned_mps.shape != (n, 3)
                or self.age_s.shape != (n,)):
            raise ValueError(f"Spheres: need centre and velocity of shape ({n}, 3) and age ({n},)")

    @classmethod
    def empty(cls) -> Spheres:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    def __len__(self) -> int:
        return len(self.radius_m)

    def select(self, mask: NDArray[np.bool_]) -> Spheres:
        return Spheres(self.centre_ned_m[mask], self.velocity_ned_mps[mask], self.radius_m[mask],
                       self.age_s[mask])

    @staticmethod
    def concat(*parts: Spheres) -> Spheres:
        return Spheres(np.concatenate([p.centre_ned_m for p in parts]).reshape(-1, 3),
                       np.concatenate([p.velocity_ned_mps for p in parts]).reshape(-1, 3),
                       np.concatenate([p.radius_m for p in parts]),
                       np.concatenate([p.age_s for p in parts]))


class Part(IntEnum):
    """Where a member passes the engaged obstacle (§2.3); NONE when not split."""

    NONE = 0
    I = 1
    II = 2
    III = 3
    IV = 4


@dataclass(frozen=True, slots=True)
class Decision:
    """What one vehicle should do next, and why: small enough to publish every tick."""

    accel_ned_mps2: Vec
    #: False when no sampled acceleration is feasible and this is the least-bad choice.
    feasible: bool
    #: How many sampled accelerations were feasible for this vehicle.
    candidates_feasible: int
    #: Formation group (the smallest member index in it); parts of a split differ.
    group: int = 0
    part: Part = Part.NONE
    #: True when the formation could not agree on one acceleration and members fly alone.
    formation_broken: bool = False
    #: Members flying this acceleration together (1: flying alone).
    group_size: int = 1
    #: Time to the nearest predicted collision at the chosen velocity (inf: none).
    time_to_collision_s: float = float("inf")


def extrapolate(spheres: Spheres, params: AvoidanceParams) -> Spheres:
    """Move each observation forward by its age at its velocity, and grow its radius.

    Why: a neighbour's state is ``comm_delay`` old when it arrives; its position now is better
    estimated by dead reckoning, and the radius grows because its acceleration is unknown.
    """
    shift = spheres.velocity_ned_mps * spheres.age_s[:, None] if params.extrapolate else 0.0
    return Spheres(spheres.centre_ned_m + shift, spheres.velocity_ned_mps,
                   spheres.radius_m + params.radius_growth_mps * spheres.age_s,
                   np.zeros(len(spheres)))


def in_cone(velocity: Vec, offset: Vec, radius: Vec,
            sphere_velocity: Vec | None = None) -> NDArray[np.bool_]:
    """Eq. 2.6 for K velocities against N spheres at once: (K, N) booleans.

    ``velocity``: (K, 3) candidate velocities; ``offset``: (N, 3) from the vehicle to each
    centre; ``radius``: (N,); ``sphere_velocity``: (N, 3), zero when omitted (then ``velocity``
    is the relative velocity itself).
    """
    closing, speed_sq, clearance_sq = _cone_terms(velocity, offset, radius, sphere_velocity)
    return (closing > 0.0) & (closing * closing > speed_sq * clearance_sq)


def time_to_collision(velocity: Vec, offset: Vec, radius: Vec,
                      sphere_velocity: Vec | None = None) -> Vec:
    """Seconds until each velocity reaches each sphere's surface: (K, N), inf if never.

    Zero when already inside and still closing. Arguments as for :func:`in_cone`.
    """
    closing, speed_sq, clearance_sq = _cone_terms(velocity, offset, radius, sphere_velocity)
    disc = closing * closing - speed_sq * clearance_sq
    hits = (closing > 0.0) & (disc > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (closing - np.sqrt(np.where(hits, disc, 0.0))) / speed_sq
    return np.where(hits, np.maximum(t, 0.0), np.inf)


def _cone_terms(velocity: Vec, offset: Vec, radius: Vec,
                sphere_velocity: Vec | None) -> tuple[Vec, Vec, Vec]:
    """(v - v_o)·l, |v - v_o|² and |l|² - r², expanded into matrix products: no (K, N, 3)."""
    sv = np.zeros_like(offset) if sphere_velocity is None else sphere_velocity
    closing = velocity @ offset.T - np.einsum("nj,nj->n", sv, offset)
    speed_sq = (np.einsum("kj,kj->k", velocity, velocity)[:, None] - 2.0 * (velocity @ sv.T)
                + np.einsum("nj,nj->n", sv, sv))
    clearance_sq = np.einsum("nj,nj->n", offset, offset) - radius * radius
    return closing, np.maximum(speed_sq, 0.0), clearance_sq


def acceleration_grid(params: AvoidanceParams) -> Vec:
    """A_u: the acceleration box sampled per axis, plus zero; (K, 3), zero first."""
    axes = [np.linspace(-a, a, params.accel_samples_per_axis) for a in params.accel_max_mps2]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    grid = grid[np.any(np.abs(grid) > 1e-12, axis=1)]
    return np.vstack([np.zeros((1, 3)), grid])


class Planner:
    """One vehicle's velocity-obstacle planner; holds only its parameters and A_u.

    Stateless between calls: the same inputs give the same :class:`Decision` in every process,
    which is what lets the members of a formation agree without a negotiation round.
    """

    def __init__(self, params: AvoidanceParams) -> None:
        self.params = params
        self.accels = acceleration_grid(params)
        self._accel_norm = np.linalg.norm(self.accels, axis=1)
        self._brake_mps2 = np.asarray(params.accel_max_mps2, dtype=float)

    def relevant(self, position: Vec, obstacles: Spheres) -> Spheres:
        """The obstacles this vehicle can see: surface within ``detection_range_m``, inflated."""
        obstacles = extrapolate(obstacles, self.params)
        surface_m = np.linalg.norm(obstacles.centre_ned_m - position, axis=1) - obstacles.radius_m
        seen = obstacles.select(surface_m <= self.params.detection_range_m)
        return Spheres(seen.centre_ned_m, seen.velocity_ned_mps,
                       seen.radius_m + self.params.radius_margin_m, seen.age_s)

    def neighbours_as_obstacles(self, position: Vec, neighbours: Spheres) -> Spheres:
        """§2.4: neighbours nearer than ``d_th`` become spheres of radius ``d_safe``."""
        neighbours = extrapolate(neighbours, self.params)
        near = np.linalg.norm(neighbours.centre_ned_m - position, axis=1) < self.params.d_th_m
        close = neighbours.select(near)
        return Spheres(close.centre_ned_m, close.velocity_ned_mps,
                       np.full(len(close), self.params.d_safe_m) + self.params.radius_margin_m
                       + (close.radius_m if len(close) else 0.0), close.age_s)

    def evaluate(self, position: Vec, velocity: Vec, target: Vec, spheres: Spheres,
                 accels: Vec | None = None) -> tuple[NDArray[np.bool_], Vec, Vec]:
        """Feasibility, target cost and smallest time to collision of each candidate.

        ``spheres`` are already relevant (see :meth:`relevant`). Returns three (K,) arrays.
        """
        p = self.params
        accels = self.accels if accels is None else accels
        dt = p.decision_dt_s
        v_next = velocity + accels * dt
        speed = np.linalg.norm(v_next, axis=1)
        feasible = (speed >= p.v_min_mps - 1e-9) & (speed <= p.v_max_mps + 1e-9)
        ttc = np.full(len(accels), np.inf)
        if len(spheres):
            t = time_to_collision(v_next, spheres.centre_ned_m - position, spheres.radius_m,
                                  spheres.velocity_ned_mps)
            if p.horizon_s is not None:
                t = np.where(t <= p.horizon_s, t, np.inf)
            ttc = t.min(axis=1)
            feasible &= ~np.isfinite(ttc)
        p_next = position + 0.5 * (velocity + v_next) * dt
        if p.target_point == "stopping":  # braking per axis, as the acceleration box is
            p_next = p_next + v_next * np.abs(v_next) / (2.0 * self._brake_mps2)
        cost = np.linalg.norm(p_next - target, axis=1)
        return feasible, cost, ttc

    def choose(self, velocity: Vec, feasible: NDArray[np.bool_], cost: Vec,
               ttc: Vec) -> tuple[int, bool]:
        """Index of the chosen candidate of A_u and whether it is feasible (deterministic)."""
        index = np.arange(len(cost))
        if feasible.any():
            return int(np.lexsort((index, self._accel_norm, np.where(feasible, cost, np.inf)))[0]), True
        # Least bad: latest collision first, then least speed-limit violation, then target.
        p = self.params
        speed = np.linalg.norm(velocity + self.accels * p.decision_dt_s, axis=1)
        excess = np.maximum(speed - p.v_max_mps, 0.0) + np.maximum(p.v_min_mps - speed, 0.0)
        return int(np.lexsort((index, cost, excess, -np.minimum(ttc, 1e9)))[0]), False

    def decide(self, position: Vec, velocity: Vec, target: Vec, obstacles: Spheres,
               neighbours: Spheres | None = None) -> Decision:
        """The single-vehicle selection of §2.2 (with §2.4 when neighbours are given)."""
        spheres = self.constraints(position, obstacles, neighbours)
        feasible, cost, ttc = self.evaluate(position, velocity, target, spheres)
        index, ok = self.choose(velocity, feasible, cost, ttc)
        return Decision(self.accels[index].copy(), ok, int(feasible.sum()),
                        time_to_collision_s=float(ttc[index]))

    def constraints(self, position: Vec, obstacles: Spheres,
                    neighbours: Spheres | None = None) -> Spheres:
        """Every sphere this vehicle must stay out of: seen obstacles and near neighbours."""
        spheres = self.relevant(position, obstacles)
        if neighbours is not None and len(neighbours):
            spheres = Spheres.concat(spheres, self.neighbours_as_obstacles(position, neighbours))
        return spheres


@dataclass(frozen=True, slots=True)
class FormationState:
    """Every member's state as one member sees it, in a fixed member order (local NED)."""

    position_ned_m: Vec  # (M, 3)
    velocity_ned_mps: Vec  # (M, 3)
    target_ned_m: Vec  # (M, 3)
    #: Age of each member's state, seconds (0 for the member deciding).
    age_s: Vec
    #: Each member's last decided acceleration (M, 3): with it, extrapolating a member's state by
    #: its age is exact while the formation flies one common acceleration, so every member sees
    #: the same formation and picks the same acceleration. ``None``: zero.
    accel_ned_mps2: Vec | None = None


def _extrapolated(planner: Planner, members: FormationState) -> tuple[Vec, Vec]:
    pos, vel = members.position_ned_m, members.velocity_ned_mps
    if not planner.params.extrapolate:
        return pos, vel
    age = members.age_s[:, None]
    accel = np.zeros_like(vel) if members.accel_ned_mps2 is None else members.accel_ned_mps2
    return pos + vel * age + 0.5 * accel * age * age, vel + accel * age


def _neighbours(planner: Planner, members: FormationState, pos: Vec, vel: Vec, i: int) -> Spheres:
    """Member ``i``'s neighbours, already extrapolated (age 0); their age still grows the radius."""
    others = np.arange(len(pos)) != i
    return Spheres(pos[others], vel[others], planner.params.radius_growth_mps * members.age_s[others],
                   np.zeros(int(others.sum())))


def decide_formation(planner: Planner, members: FormationState, obstacles: Spheres,
                     strategy: Strategy) -> list[Decision]:
    """Decisions for every member of a formation, deterministically.

    Every process of a formation calls this on the same snapshot (every member's state at one
    common time, in one member order) and so reaches the same common acceleration without a
    negotiation round. Each member then checks the result against its own fresh state with
    :func:`confirm`.
    """
    m = len(members.position_ned_m)
    pos, vel = _extrapolated(planner, members)
    constraints = [planner.constraints(pos[i], obstacles, _neighbours(planner, members, pos, vel, i))
                   for i in range(m)]
    evals = [planner.evaluate(pos[i], vel[i], members.target_ned_m[i], constraints[i])
             for i in range(m)]
    own = [planner.choose(vel[i], f, c, t) for i, (f, c, t) in enumerate(evals)]
    own_decisions = [Decision(planner.accels[k].copy(), ok, int(evals[i][0].sum()), group=i,
                              time_to_collision_s=float(evals[i][2][k]))
                     for i, (k, ok) in enumerate(own)]
    if strategy == "independent" or m == 1:
        return own_decisions

    parts = [Part.NONE] * m
    groups: list[list[int]] = [list(range(m))]
    # Near the goal the formation dissolves so that every member settles into its own slot.
    goal_m = np.linalg.norm(pos.mean(axis=0) - members.target_ned_m.mean(axis=0))
    if goal_m < planner.params.formation_release_m:
        groups = [[i] for i in range(m)]
    elif strategy == "split":
        engaged = engaged_obstacle(pos, vel, planner.relevant(pos.mean(axis=0), obstacles))
        if engaged is None:
            groups = [[i] for i in range(m)]
        else:
            v_next = np.array([vel[i] + own_decisions[i].accel_ned_mps2 * planner.params.decision_dt_s
                               for i in range(m)])
            parts = [split_part(pos[i], v_next[i], pos.mean(axis=0), *engaged) for i in range(m)]
            groups = [[i for i in range(m) if parts[i] == part] for part in Part if part != Part.NONE]
    groups = [g for g in groups if g]
    out: list[Decision] = [own_decisions[0]] * m
    for group in groups:
        for i, d in zip(group, _keep(planner, group, own, evals, own_decisions)):
            out[i] = Decision(d.accel_ned_mps2, d.feasible, d.candidates_feasible, group=min(group),
                              part=parts[i], formation_broken=d.formation_broken,
                              group_size=1 if d.formation_broken else len(group),
                              time_to_collision_s=d.time_to_collision_s)
    return out


def confirm(planner: Planner, decision: Decision, members: FormationState, i: int,
            position: Vec, velocity: Vec, obstacles: Spheres) -> Decision:
    """Member ``i``'s own decision from the formation's, with its fresh state.

    The snapshot the formation decided on is a little old. A member flying alone decides again
    on its fresh state. A member of a group keeps the common acceleration while it is feasible
    for it now, nudged toward its slot (``shape_gain``) by the feasible candidate nearest to
    the common acceleration plus the correction; if the common acceleration is not feasible
    now, it avoids on its own (``formation_broken``) rather than follow the formation into a
    cone.
    """
    pos, vel = _extrapolated(planner, members)
    neighbours = _neighbours(planner, members, pos, vel, i)
    target = members.target_ned_m[i]
    if decision.group_size > 1:
        spheres = planner.constraints(position, obstacles, neighbours)
        feasible, cost, _ = planner.evaluate(position, velocity, target, spheres)
        common = np.all(planner.accels == decision.accel_ned_mps2, axis=1)
        if feasible[common].any():
            wanted = decision.accel_ned_mps2
            if decision.group_size == len(pos):  # the slots are the whole formation's
                wanted = wanted + _slot_correction(planner.params.shape_gain, members, pos, vel, i,
                                                   position, velocity)
            near = np.where(feasible, np.linalg.norm(planner.accels - wanted, axis=1), np.inf)
            k = int(np.lexsort((np.arange(len(cost)), cost, near))[0])
            return Decision(planner.accels[k].copy(), True, int(feasible.sum()), decision.group,
                            decision.part, False, decision.group_size,
                            decision.time_to_collision_s)
    own = planner.decide(position, velocity, target, obstacles, neighbours)
    return Decision(own.accel_ned_mps2, own.feasible, own.candidates_feasible,
                    group=decision.group, part=decision.part,
                    formation_broken=decision.group_size > 1 or decision.formation_broken,
                    time_to_collision_s=own.time_to_collision_s)


def _slot_correction(gain: float, members: FormationState, pos: Vec, vel: Vec, i: int,
                     position: Vec, velocity: Vec) -> Vec:
    """Critically damped pull toward member ``i``'s slot relative to the formation's centre.

    A common acceleration keeps every shape error the formation has; this restores the shape.
    """
    if gain == 0.0:
        return np.zeros(3)
    slot = members.target_ned_m[i] - members.target_ned_m.mean(axis=0)
    return (gain * (pos.mean(axis=0) + slot - position)
            + 2.0 * np.sqrt(gain) * (vel.mean(axis=0) - velocity))


def _keep(planner: Planner, group: list[int], own: list[tuple[int, bool]],
          evals: list[tuple[NDArray[np.bool_], Vec, Vec]],
          own_decisions: list[Decision]) -> list[Decision]:
    """Formation keeping inside one group: one common acceleration for all its members."""
    if len(group) == 1:
        return [own_decisions[group[0]]]
    everyone = np.logical_and.reduce([evals[i][0] for i in group])
    total_cost = np.sum([evals[i][1] for i in group], axis=0)
    # The paper's rule: the common acceleration is one of the members' own best ones.
    proposals = sorted({own[i][0] for i in group if own[i][1]})
    accepted = [k for k in proposals if everyone[k]]
    if accepted:
        k = min(accepted, key=lambda k: (total_cost[k], k))
    elif everyone.any():  # fallback: the best of the whole grid that every member accepts
        k = int(np.lexsort((np.arange(len(total_cost)), np.where(everyone, total_cost, np.inf)))[0])
    else:  # no common acceleration: each member avoids on its own
        return [Decision(own_decisions[i].accel_ned_mps2, own_decisions[i].feasible,
                         own_decisions[i].candidates_feasible, formation_broken=True,
                         time_to_collision_s=own_decisions[i].time_to_collision_s) for i in group]
    return [Decision(planner.accels[k].copy(), True, int(evals[i][0].sum()),
                     time_to_collision_s=float(evals[i][2][k])) for i in group]


def engaged_obstacle(positions: Vec, velocities: Vec,
                     obstacles: Spheres) -> tuple[Vec, Vec, float] | None:
    """The obstacle the formation must split around, or None.

    An obstacle is engaged while it still closes on the formation's centroid and the centroid's
    straight-line miss distance is under its radius plus the formation's own radius: the members
    could not all pass on one side without changing shape. The one with the earliest closest
    approach wins. Stateless, so every member finds the same one.
    """
    if not len(obstacles):
        return None
    centroid, v_mean = positions.mean(axis=0), velocities.mean(axis=0)
    spread_m = float(np.max(np.linalg.norm(positions - centroid, axis=1)))
    offset = obstacles.centre_ned_m - centroid
    rel = v_mean - obstacles.velocity_ned_mps
    closing = np.einsum("nj,nj->n", offset, rel)
    speed_sq = np.maximum(np.einsum("nj,nj->n", rel, rel), 1e-12)
    t_cpa = closing / speed_sq
    miss = np.linalg.norm(offset - rel * t_cpa[:, None], axis=1)
    engaged = (closing > 0.0) & (miss < obstacles.radius_m + spread_m)
    if not engaged.any():
        return None
    n = int(np.argmin(np.where(engaged, t_cpa, np.inf)))
    return obstacles.centre_ned_m[n], obstacles.velocity_ned_mps[n], float(obstacles.radius_m[n])


def split_part(position: Vec, next_velocity: Vec, formation_centre: Vec, obstacle_centre: Vec,
               obstacle_velocity: Vec, radius_m: float) -> Part:
    """Table 1 (missing from the paper's text), reconstructed: which part a member passes through.

    The paper cuts the obstacle by the xy and yz planes fixed on it (Fig. 3) and measures, in each
    plane, θ (axis to the UAV→obstacle line), θ_v (axis to the next relative velocity V_uo) and
    the cone half-angle β (Fig. 6), with Δθ = θ_v - θ (Eq. 2.10). Its formation flies along its y
    axis, so its xy plane is the horizontal plane and its yz plane the vertical plane that
    contains the line of sight. We fix those planes on the obstacle in the same way for any
    heading: y' is the horizontal direction from the formation's centre to the obstacle, z' is
    up, x' = y' × z' (to the right). Then the sign of Δθ_xy says whether V_uo turns left or right
    of the obstacle and the sign of Δθ_yz whether it passes above or below:

    ========  ===============  ===============  ===========================
    part      Δθ_xy            Δθ_yz            passes the obstacle
    ========  ===============  ===============  ===========================
    I         > 0 (left)       > 0 (above)      upper left
    II        < 0 (right)      > 0 (above)      upper right
    III       < 0 (right)      < 0 (below)      lower right
    IV        > 0 (left)       < 0 (below)      lower left
    ========  ===============  ===============  ===========================

    β (the half-angle of the cone projected into a plane) says in which plane a member clears
    the obstacle (|Δθ| >= β there); it does not move a member to another part, because the
    quarter a velocity points into is fixed by the two signs alone. The one case the signs leave
    open, Δθ = 0 in a plane (flying dead centre there), takes its side in that plane from the
    member's offset from the formation's centre, so that members on either side of the formation
    part to either side.
    """
    los_h = obstacle_centre[:2] - formation_centre[:2]
    if np.linalg.norm(los_h) < 1e-9:
        los_h = np.array([1.0, 0.0])
    y_axis = np.array([*(los_h / np.linalg.norm(los_h)), 0.0])
    z_axis = np.array([0.0, 0.0, -1.0])  # up, in NED
    x_axis = np.cross(y_axis, z_axis)  # right of the line of sight
    to_frame = np.stack([x_axis, y_axis, z_axis])
    l_vec = to_frame @ (obstacle_centre - position)
    v_rel = to_frame @ (next_velocity - obstacle_velocity)
    side = to_frame @ (position - formation_centre)
    d_xy = _delta_theta(l_vec[0], l_vec[1], v_rel[0], v_rel[1])  # > 0 turns left (toward -x')
    d_yz = _delta_theta(l_vec[1], l_vec[2], v_rel[1], v_rel[2])  # > 0 passes above
    left = d_xy > 0.0 if abs(d_xy) > 1e-9 else side[0] <= 0.0
    above = d_yz > 0.0 if abs(d_yz) > 1e-9 else side[2] >= 0.0
    if left:
        return Part.I if above else Part.IV
    return Part.II if above else Part.III


def _delta_theta(l_h: float, l_v: float, v_h: float, v_v: float) -> float:
    """Eq. 2.10 in one plane: θ_v - θ wrapped to [-π, π]."""
    return float(np.angle(np.exp(1j * (np.arctan2(v_v, v_h) - np.arctan2(l_v, l_h)))))
