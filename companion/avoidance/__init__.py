"""The avoidance core: 3-D velocity obstacles and acceleration selection (Wang & Hu).

Pure numpy (and its hot loops compiled, :mod:`companion.kernels`), no I/O, no clocks: arrays
in, :class:`Decision` out. The companion daemon, the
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
   least violates the altitude limits and then maximises the smallest time to collision over
   all cones (speed-limit violations and target distance break ties), and the decision says
   ``feasible=False``.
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

8. **Other vehicles (ours).** Vehicles outside one's formation are ``cooperative`` spheres:
   reciprocal cones (apex at the mean of the two velocities) with a side rule, counted from
   when they could be reached within ``vehicle_horizon_s`` (see :meth:`Planner.evaluate`).
9. **Ground and ceiling (ours).** No candidate's stopping path may cross ``min_altitude_m``
   or ``max_altitude_m``.

Beyond the paper, each a switch in :class:`AvoidanceParams`: a time horizon on the cone
(``horizon_s``), radius inflation for sensing error and for the age of an observation
(``radius_margin_m``, ``radius_growth_mps``), extrapolation of observations by their age
(:func:`extrapolate`), a braking-aware target point (``target_point="stopping"``), a pull back
to the formation's slots (``shape_gain``) and the formation's release near its goal
(``formation_release_m``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = ["WRONG_SIDE_RADII", "AvoidanceParams", "Decision", "Evaluation", "FormationState",
           "Part", "Planner", "Spheres", "Strategy", "acceleration_grid", "confirm",
           "confirm_evaluated", "decide_formation", "decide_formation_shared", "engaged_obstacle",
           "evaluate_members", "extrapolate", "formation_labels", "in_cone", "members_as_seen",
           "plan_formation", "split_part", "time_to_collision"]

Vec = NDArray[np.float64]
Strategy = Literal["keep", "split", "independent"]

#: A cooperative vehicle's cone is widened to this many radii on the side it should not pass.
WRONG_SIDE_RADII = 2.0


@dataclass(frozen=True, slots=True)
class AvoidanceParams:
    """Limits and switches of the algorithm; one object per vehicle (they may differ).

    This is the one declaration of the defaults: the scenario's and the companion's ``[limits]``
    tables take theirs from here.
    """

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
    radius_margin_m: float = 1.0
    #: Added to a radius per second of observation age: how far an unseen object may stray.
    radius_growth_mps: float = 1.0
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
    #: A cooperative vehicle's (whole) cone counts only when some candidate could reach it
    #: within this time (``None``: always, like an obstacle's). Why: in a crowd every pair is
    #: on a collision course sometime (a sphere swap meets at the centre); what matters now is
    #: the next few seconds, as ORCA's time horizon says. Pruning only: no cone is cut.
    vehicle_horizon_s: float | None = 5.0
    #: Altitude (up from d = 0 of the local frame, the ground the vehicles start from) that no
    #: candidate's stopping path may go below; ``None``: no floor.
    min_altitude_m: float | None = 2.0
    #: Altitude no candidate's stopping path may go above; ``None``: no ceiling.
    max_altitude_m: float | None = None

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
        if self.vehicle_horizon_s is not None and self.vehicle_horizon_s <= 0.0:
            problems.append("vehicle_horizon_s must be positive or None")
        if min(self.radius_margin_m, self.radius_growth_mps, self.shape_gain) < 0.0:
            problems.append("radius_margin_m, radius_growth_mps and shape_gain must be >= 0")
        if self.target_point not in ("paper", "stopping"):
            problems.append(f"target_point must be 'paper' or 'stopping', got {self.target_point!r}")
        floor, ceiling = self.min_altitude_m, self.max_altitude_m
        if floor is not None and ceiling is not None and not floor < ceiling:
            problems.append(f"need min_altitude_m ({floor}) < max_altitude_m ({ceiling})")
        values = (self.v_min_mps, self.v_max_mps, self.decision_dt_s, self.detection_range_m,
                  self.d_safe_m, self.d_th_m, self.radius_margin_m, self.radius_growth_mps,
                  self.formation_release_m, *self.accel_max_mps2,
                  *(x for x in (self.horizon_s, self.vehicle_horizon_s, floor, ceiling)
                    if x is not None))
        if not all(np.isfinite(values)):
            problems.append("every limit must be a finite number")
        if problems:
            raise ValueError("invalid avoidance parameters: " + "; ".join(problems))


@dataclass(frozen=True, slots=True)
class Spheres:
    """Spherical objects to avoid, in local NED: obstacles, or vehicles as obstacles.

    ``age_s`` is how old each observation is when the decision is made; :func:`extrapolate`
    uses it. ``cooperative`` marks other vehicles that avoid too: their cone is reciprocal
    (see :meth:`Planner.evaluate`). Arrays are float64: centre (N, 3), velocity (N, 3), radius
    (N,), age (N,); cooperative is bool (N,).
    """

    centre_ned_m: Vec
    velocity_ned_mps: Vec
    radius_m: Vec
    #: ``None``: observed just now (all zero).
    age_s: Vec = None  # type: ignore[assignment]
    #: ``None``: none of them avoids (all False).
    cooperative: NDArray[np.bool_] = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        n = len(self.radius_m)
        if self.age_s is None:
            object.__setattr__(self, "age_s", np.zeros(n))
        if self.cooperative is None:
            object.__setattr__(self, "cooperative", np.zeros(n, dtype=bool))
        if (self.centre_ned_m.shape != (n, 3) or self.velocity_ned_mps.shape != (n, 3)
                or self.age_s.shape != (n,) or self.cooperative.shape != (n,)):
            raise ValueError(f"Spheres: need centre and velocity of shape ({n}, 3), "
                             f"age and cooperative ({n},)")

    @classmethod
    def empty(cls) -> Spheres:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    @classmethod
    def vehicles(cls, centre_ned_m: Vec, velocity_ned_mps: Vec, age_s: Vec,
                 d_safe_m: float) -> Spheres:
        """Vehicles outside one's formation: cooperative spheres of radius ``d_safe_m``."""
        n = len(centre_ned_m)
        return cls(np.asarray(centre_ned_m, dtype=float).reshape(n, 3),
                   np.asarray(velocity_ned_mps, dtype=float).reshape(n, 3),
                   np.full(n, float(d_safe_m)), np.asarray(age_s, dtype=float).reshape(n),
                   np.ones(n, dtype=bool))

    def __len__(self) -> int:
        return len(self.radius_m)

    def select(self, mask: NDArray[np.bool_]) -> Spheres:
        return Spheres(self.centre_ned_m[mask], self.velocity_ned_mps[mask], self.radius_m[mask],
                       self.age_s[mask], self.cooperative[mask])

    @staticmethod
    def concat(*parts: Spheres) -> Spheres:
        """All of ``parts`` in one; the one non-empty part itself, not a copy, when the others
        are empty (Spheres are never written into)."""
        filled = [p for p in parts if len(p)]
        if len(filled) <= 1:
            return filled[0] if filled else Spheres.empty()
        return Spheres(np.concatenate([p.centre_ned_m for p in filled]).reshape(-1, 3),
                       np.concatenate([p.velocity_ned_mps for p in filled]).reshape(-1, 3),
                       np.concatenate([p.radius_m for p in filled]),
                       np.concatenate([p.age_s for p in filled]),
                       np.concatenate([p.cooperative for p in filled]))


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
                   np.zeros(len(spheres)), spheres.cooperative)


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
    return _ttc(closing, speed_sq, clearance_sq)


def _ttc(closing: Vec, speed_sq: Vec, clearance_sq: Vec) -> Vec:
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
    """A_u: the acceleration box sampled per axis, plus zero; (K, 3).

    The box's samples in C order (north slowest), then zero if the samples do not hold it (an
    even count per axis). That order lets the planner compute every per-axis term once per axis
    and combine them by broadcasting (see :class:`Planner`).
    """
    axes = _axes(params)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    if params.accel_samples_per_axis % 2 == 0:
        grid = np.vstack([grid, np.zeros((1, 3))])
    return grid


def _axes(params: AvoidanceParams) -> list[Vec]:
    axes = [np.linspace(-a, a, params.accel_samples_per_axis) for a in params.accel_max_mps2]
    if params.accel_samples_per_axis % 2:  # exactly zero in the middle, not 1e-17
        for axis in axes:
            axis[params.accel_samples_per_axis // 2] = 0.0
    return axes


@dataclass(frozen=True, slots=True)
class _Pairs:
    """The (vehicle, sphere) pairs that can constrain a candidate, sorted by vehicle.

    ``offset``: centre minus position; ``rel``: the vehicle's velocity minus the cone's apex
    (the sphere's velocity, or for a cooperative one the mean of both velocities, where the
    relative velocity when both do their half is twice ``rel``).
    """

    vehicle: NDArray[np.intp]
    offset: Vec
    rel: Vec
    radius: Vec
    cooperative: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.vehicle)

    def take(self, index: NDArray[np.intp]) -> _Pairs:
        return _Pairs(self.vehicle[index], self.offset[index], self.rel[index], self.radius[index],
                      self.cooperative[index])


@dataclass(frozen=True, slots=True)
class Evaluation:
    """Every candidate of V vehicles, from one batch: (V, K) arrays, row v for vehicle v.

    Times to collision are not computed here: only the least-bad choice (no candidate feasible)
    and the chosen candidate's report need them, so :meth:`Planner.time_to_collision` computes
    them for the rows and candidates asked for.
    """

    #: Outside every cone, inside the speed limits, above the floor and below the ceiling.
    feasible: NDArray[np.bool_]
    #: Feasible and passing every cooperative vehicle on the agreed side.
    preferred: NDArray[np.bool_]
    #: Distance of the (stopping or next) point to the target.
    cost: Vec
    position: Vec  # (V, 3)
    velocity: Vec  # (V, 3)
    pairs: _Pairs
    #: Row v's pairs are ``pairs[starts[v]:starts[v + 1]]``.
    starts: NDArray[np.intp]
    #: Feasible candidates per row (V,): counted once, every decision reports its row's.
    feasible_count: NDArray[np.intp]


class Planner:
    """One vehicle's velocity-obstacle planner; holds only its parameters and A_u.

    Stateless between calls: the same inputs give the same :class:`Decision` in every process,
    which is what lets the members of a formation agree without a negotiation round.

    Speed: A_u is a tensor product of three axes, so every per-axis term (next velocity, the
    stopping point) is computed on 3 x n samples and combined over the grid; a cone is two or
    three linear forms on the basis ``[a·Δt, 1, |a·Δt|²]``; spheres that no candidate's
    velocity can reach this step are dropped before the grid is tested (lossless). The loops
    run compiled (:mod:`companion.kernels`), behind this same API.
    """

    def __init__(self, params: AvoidanceParams) -> None:
        # Imported here, not with this module: numba takes ~0.2 s to import, which every process
        # that never plans (router, mission control, monitor, --help) need not pay.
        from .. import kernels
        #: Seconds this process took to compile or load the kernels (before any decision).
        self.kernels_ready_s = kernels.warm_up()
        self._kernels = kernels
        self.params = params
        #: The parameters as bytes, once: digests of what a decision depends on start with it.
        self.params_repr = repr(params).encode()
        self.accels = acceleration_grid(params)
        self._accel_norm = np.linalg.norm(self.accels, axis=1)
        self._brake_mps2 = np.asarray(params.accel_max_mps2, dtype=float)
        self._ax_dt = np.stack([a * params.decision_dt_s for a in _axes(params)])  # (3, n)
        a_dt = self.accels * params.decision_dt_s
        self._a_dt = np.ascontiguousarray(a_dt)
        self._basis = np.ascontiguousarray(np.vstack([a_dt.T, np.ones(len(a_dt)), np.einsum(
            "kj,kj->k", a_dt, a_dt)]), dtype=np.float32)  # (5, K), rows contiguous for SIMD
        self._half_inv_brake = 0.5 / self._brake_mps2
        self._altitude_limited = params.min_altitude_m is not None or params.max_altitude_m is not None
        #: d of the floor and of the ceiling (+inf, -inf: none), as the kernels take them.
        self._limits_d = (np.inf if params.min_altitude_m is None else -params.min_altitude_m,
                          -np.inf if params.max_altitude_m is None else -params.max_altitude_m)
        self._extra_zero = params.accel_samples_per_axis % 2 == 0
        #: Largest change of velocity one step can make: the box's corner.
        self._reach_mps = float(np.linalg.norm(self._brake_mps2) * params.decision_dt_s)
        self.zero_index = int(np.flatnonzero(self._accel_norm == 0.0)[0])
        self._index = {tuple(a): k for k, a in enumerate(self.accels.tolist())}

    def index_of(self, accel_ned_mps2: Vec) -> int | None:
        """The grid index of a candidate acceleration (exactly one of :attr:`accels`), or None."""
        return self._index.get(tuple(np.asarray(accel_ned_mps2, dtype=float).tolist()))

    # -- which spheres count -------------------------------------------------------------------

    def relevant(self, position: Vec, obstacles: Spheres) -> Spheres:
        """The obstacles this vehicle can see: surface within ``detection_range_m``, inflated."""
        obstacles = extrapolate(obstacles, self.params)
        surface_m = np.linalg.norm(obstacles.centre_ned_m - position, axis=1) - obstacles.radius_m
        seen = obstacles.select(surface_m <= self.params.detection_range_m)
        return Spheres(seen.centre_ned_m, seen.velocity_ned_mps,
                       seen.radius_m + self.params.radius_margin_m, seen.age_s, seen.cooperative)

    def neighbours_as_obstacles(self, position: Vec, neighbours: Spheres) -> Spheres:
        """§2.4: neighbours nearer than ``d_th`` become spheres of radius ``d_safe``."""
        neighbours = extrapolate(neighbours, self.params)
        near = np.linalg.norm(neighbours.centre_ned_m - position, axis=1) < self.params.d_th_m
        close = neighbours.select(near)
        return Spheres(close.centre_ned_m, close.velocity_ned_mps,
                       np.full(len(close), self.params.d_safe_m) + self.params.radius_margin_m
                       + (close.radius_m if len(close) else 0.0), close.age_s)

    def constraints(self, position: Vec, obstacles: Spheres,
                    neighbours: Spheres | None = None) -> Spheres:
        """Every sphere this vehicle must stay out of: seen obstacles and other vehicles (both
        at ``detection_range_m``, other vehicles cooperative) and near formation neighbours."""
        spheres = self.relevant(position, obstacles)
        if neighbours is not None and len(neighbours):
            spheres = Spheres.concat(spheres, self.neighbours_as_obstacles(position, neighbours))
        return spheres

    def scene(self, position: Vec, velocity: Vec, formation: NDArray[np.intp], seen: Spheres,
              seen_formation: NDArray[np.intp], self_index: NDArray[np.intp],
              obstacles: Spheres) -> tuple[Spheres, NDArray[np.bool_]]:
        """The constraints of V vehicles at once: one sphere list and a (V, S) visibility mask.

        ``seen`` are the vehicles as the deciders see them (W rows, ``seen_formation`` their
        formations); row v of the mask keeps the obstacles in range, the members of v's own
        formation nearer than ``d_th`` (§2.4, plain cones) and every vehicle of another
        formation in range (cooperative cones); ``self_index[v]`` is v's own row in ``seen``
        (-1: none). Same result, row by row, as :meth:`constraints`.
        """
        p = self.params
        obs = self.relevant_all(obstacles)
        seen = extrapolate(seen, p)
        w = len(seen)
        radius = seen.radius_m + p.d_safe_m + p.radius_margin_m
        spheres = Spheres(
            np.concatenate([obs.centre_ned_m, seen.centre_ned_m, seen.centre_ned_m]).reshape(-1, 3),
            np.concatenate([obs.velocity_ned_mps, seen.velocity_ned_mps,
                            seen.velocity_ned_mps]).reshape(-1, 3),
            np.concatenate([obs.radius_m, radius, radius]), None,
            np.concatenate([obs.cooperative, np.zeros(w, bool), np.ones(w, bool)]))
        pos = np.asarray(position, dtype=float).reshape(-1, 3)
        # vehicle_horizon_s on whole matrices first, a little wide (the exact rule is
        # kernels.gather_pairs), so that only the vehicles near in time are gathered into pairs.
        visible = self._kernels.visibility(
            _c(pos), _c(np.asarray(velocity, dtype=float).reshape(-1, 3)), _c(formation, np.intp),
            _c(np.broadcast_to(self_index, len(pos)), np.intp), _c(obs.centre_ned_m),
            _c(obs.radius_m), _c(seen.centre_ned_m), _c(seen.velocity_ned_mps), _c(radius),
            _c(seen_formation, np.intp), p.detection_range_m, p.d_th_m,
            np.inf if p.vehicle_horizon_s is None else p.vehicle_horizon_s, self._reach_mps)
        return spheres, visible

    def relevant_all(self, obstacles: Spheres) -> Spheres:
        """Obstacles extrapolated and inflated, for every position (range is tested per pair)."""
        obstacles = extrapolate(obstacles, self.params)
        return Spheres(obstacles.centre_ned_m, obstacles.velocity_ned_mps,
                       obstacles.radius_m + self.params.radius_margin_m, None, obstacles.cooperative)

    # -- the candidates ------------------------------------------------------------------------

    def evaluate(self, position: Vec, velocity: Vec, target: Vec, spheres: Spheres,
                 visible: NDArray[np.bool_] | None = None, prune: bool = True) -> Evaluation:
        """Feasibility, side preference and target cost of every candidate of V vehicles.

        ``position``, ``velocity``, ``target``: (V, 3) or (3,); ``spheres`` already relevant
        (:meth:`constraints` or :meth:`scene`); ``visible`` (V, S): which spheres count for
        which vehicle (``None``: all for all).

        A cooperative sphere is another vehicle that avoids too. Its cone is reciprocal (RVO):
        the apex is at the mean of the two velocities, so each vehicle takes half of the
        avoidance and two vehicles closing on each other do not both dodge fully and then both
        come back (the oscillation of plain velocity obstacles). Symmetric encounters have no
        preferred side, and two vehicles could each choose the same side and stay on a collision
        course: so the candidates that pass another vehicle on the left (counter to the
        right-hand rule, seen in the horizontal plane) within ``WRONG_SIDE_RADII`` radii are
        feasible but not *preferred*, and :meth:`choose` takes a preferred one when there is
        one. The rule is symmetric in the pair (both see the same sign), so both keep right.
        """
        p = self.params
        pos = _c(np.reshape(position, (-1, 3)))
        vel = _c(np.reshape(velocity, (-1, 3)))
        tgt = _c(np.reshape(target, (-1, 3)))
        feasible, cost = self._own(pos, vel, tgt)
        pairs, starts = self._pairs(pos, vel, spheres, visible, prune)
        preferred = feasible.copy()
        if len(pairs):
            blocked, wrong = self._cones(pairs, starts)
            feasible &= ~blocked
            preferred &= ~blocked & ~wrong
        return Evaluation(feasible, preferred, cost, pos, vel, pairs, starts,
                          np.count_nonzero(feasible, axis=1) if len(pos) > 1
                          else np.array([np.count_nonzero(feasible)]))

    def _own(self, pos: Vec, vel: Vec, tgt: Vec) -> tuple[NDArray[np.bool_], Vec]:
        """Speed and altitude limits, and the target cost, of every candidate: two (V, K).

        Per axis on the n samples, then combined over the grid (:func:`kernels.own_grid`);
        a limit no candidate can reach this step is not tested.
        """
        p = self.params
        dt, v = p.decision_dt_s, len(pos)
        ok, cost = np.empty((v, p.accel_samples_per_axis ** 3), dtype=bool), np.empty(
            (v, p.accel_samples_per_axis ** 3))
        self._kernels.own_grid(pos, vel, tgt, self._ax_dt, self._half_inv_brake, dt,
                         p.target_point == "stopping", p.v_max_mps, p.v_min_mps, self._reach_mps,
                         self._brake_mps2[2], *self._limits_d, ok, cost)
        if not self._extra_zero:
            return ok, cost
        # The zero candidate of an even grid: the vehicle's own velocity.
        d0 = pos + vel * dt - tgt
        if p.target_point == "stopping":
            d0 = d0 + vel * np.abs(vel) * self._half_inv_brake
        s0 = np.einsum("vj,vj->v", vel, vel)
        ok0 = (s0 <= (p.v_max_mps + 1e-9) ** 2) & (s0 >= max(p.v_min_mps - 1e-9, 0.0) ** 2)
        if self._altitude_limited:
            ok0 &= self._vertical_violation(pos, vel)[:, -1] == 0.0
        return (np.concatenate([ok, ok0[:, None]], axis=1),
                np.concatenate([cost, np.sqrt(np.einsum("vj,vj->v", d0, d0))[:, None]], axis=1))

    def _vertical_violation(self, pos: Vec, vel: Vec) -> Vec:
        """Metres by which each vertical sample's stopping path goes below the floor or above
        the ceiling, beyond where the vehicle already is (so one below the floor may climb):
        (V, n), plus the zero of an even grid last.

        The stopping path is the next position (trapezoid rule) and then braking vertically at
        full deceleration: its lowest (highest) point must stay above (below) the limit.
        """
        vz = vel[:, 2, None] + self._ax_dt[2][None, :]
        if self._extra_zero:
            vz = np.concatenate([vz, vel[:, 2, None]], axis=1)
        return self._kernels.vertical_violation(_c(pos[:, 2]), _c(vel[:, 2]), vz,
                                          self.params.decision_dt_s, self._brake_mps2[2],
                                          *self._limits_d)

    def _pairs(self, pos: Vec, vel: Vec, spheres: Spheres, visible: NDArray[np.bool_] | None,
               prune: bool) -> tuple[_Pairs, NDArray[np.intp]]:
        """The pairs that count, by vehicle (:func:`kernels.gather_pairs`: the rule of
        ``vehicle_horizon_s``, and the lossless pruning, where the reasoning is)."""
        p = self.params
        mask = np.ones((len(pos), len(spheres)), dtype=bool) if visible is None else visible
        pairs = _Pairs(*self._kernels.gather_pairs(
            _c(mask, bool), pos, vel, _c(spheres.centre_ned_m), _c(spheres.velocity_ned_mps),
            _c(spheres.radius_m), _c(spheres.cooperative, bool), self._reach_mps, WRONG_SIDE_RADII,
            np.inf if p.vehicle_horizon_s is None else p.vehicle_horizon_s,
            np.inf if p.horizon_s is None else p.horizon_s, prune))
        if len(pos) == 1:
            return pairs, np.array([0, len(pairs)])
        return pairs, np.searchsorted(pairs.vehicle, np.arange(len(pos) + 1))

    def _cones(self, pairs: _Pairs, starts: NDArray[np.intp]) -> tuple[NDArray[np.bool_],
                                                                    NDArray[np.bool_]]:
        """(V, K): candidates inside some cone; and on the wrong side of a cooperative one."""
        v_count = len(starts) - 1
        k = len(self.accels)
        blocked = np.zeros((v_count, k), dtype=bool)
        wrong = np.zeros((v_count, k), dtype=bool)
        horizon_s = self.params.horizon_s
        if horizon_s is not None:  # the cones cut at horizon_s, float64, no side rule
            for row in range(v_count):
                if starts[row + 1] > starts[row]:
                    blocked[row] = self._row_times(pairs, starts, row, self._a_dt) <= horizon_s
            return blocked, wrong
        coeff, kind, widen = self._cone_coefficients(pairs)
        self._kernels.cone_flags(_c(pairs.vehicle, np.intp), kind, coeff, widen, self._basis,
                                 blocked, wrong)
        return blocked, wrong

    def _cone_coefficients(self, pairs: _Pairs) -> tuple[NDArray[np.float32], NDArray[np.int8],
                                                    NDArray[np.float32]]:
        """Each pair's cone as float32 linear forms on the basis (see
        :func:`kernels.cone_coefficients`, where the plain and the sided cones are derived)."""
        return self._kernels.cone_coefficients(_c(pairs.offset), _c(pairs.rel), _c(pairs.radius),
                                               _c(pairs.cooperative, bool), WRONG_SIDE_RADII)

    def _row_times(self, pairs: _Pairs, starts: NDArray[np.intp], row: int, a_dt: Vec) -> Vec:
        """Smallest time to collision of row ``row``'s pairs, per candidate ``a_dt`` (K, 3),
        before any horizon; inf for a row without pairs."""
        lo, hi = starts[row], starts[row + 1]
        return self._kernels.min_time_to_collision(
            _c(pairs.offset[lo:hi]), _c(pairs.rel[lo:hi]), _c(pairs.radius[lo:hi]),
            np.where(pairs.cooperative[lo:hi], 0.5, 1.0), a_dt, np.inf)

    def time_to_collision(self, evaluation: Evaluation, row: int,
                          candidates: NDArray[np.intp] | None = None) -> Vec:
        """Smallest time to collision of row ``row``'s candidates (all when ``None``).

        For a cooperative sphere, the time if the other vehicle does its half (half the time
        of the velocity relative to the reciprocal apex).
        """
        a_dt = self._a_dt if candidates is None else self._a_dt[np.asarray(candidates)]
        t = self._row_times(evaluation.pairs, evaluation.starts, row, a_dt)
        if self.params.horizon_s is not None:
            t[t > self.params.horizon_s] = np.inf
        return t

    # -- the choice ----------------------------------------------------------------------------

    def choose(self, evaluation: Evaluation) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """Chosen candidate of every row and whether it is feasible (deterministic).

        A preferred candidate nearest the target if there is one, else a feasible one nearest
        the target; ties to the smaller ``|a|``, then the grid index. With none feasible, the
        least bad (:meth:`least_bad`).
        """
        ev = evaluation
        rows = len(ev.cost)
        index, ok = np.zeros(rows, dtype=np.intp), np.zeros(rows, dtype=bool)
        self._kernels.choose_rows(_c(ev.preferred, bool), _c(ev.feasible, bool), _c(ev.cost),
                            self._accel_norm, index, ok)
        if not ok.all():
            for row in np.flatnonzero(~ok):
                index[row] = self.least_bad(ev, int(row))
        return index, ok

    def nearest_feasible(self, feasible: NDArray[np.bool_], wanted: Vec, cost: Vec) -> int:
        """The feasible candidate nearest the acceleration ``wanted``, ties to the least
        ``cost``, then the lower index (:func:`kernels.nearest_feasible`); -1: none."""
        return int(self._kernels.nearest_feasible(_c(feasible, bool), self.accels,
                                                  _c(wanted), _c(cost)))

    def least_bad(self, evaluation: Evaluation, row: int) -> int:
        """No feasible candidate: the ground and ceiling first (the least altitude violation),
        then the latest predicted collision, the least speed-limit violation, the target."""
        p = self.params
        pos, vel = evaluation.position[row:row + 1], evaluation.velocity[row:row + 1]
        vertical = (self._vertical_violation(pos, vel)[0] if self._altitude_limited
                    else np.zeros(p.accel_samples_per_axis + self._extra_zero))
        return self._kernels.least_bad(_c(vel[0]), self._a_dt, p.accel_samples_per_axis,
                                       p.v_max_mps, p.v_min_mps, vertical,
                                       self.time_to_collision(evaluation, row),
                                       _c(evaluation.cost[row]))

    def decision(self, evaluation: Evaluation, row: int, index: int, ok: bool,
                 **fields: object) -> Decision:
        """The :class:`Decision` for candidate ``index`` of row ``row``."""
        if ok and self.params.horizon_s is None:
            ttc = float("inf")  # feasible without a horizon: outside every cone
        else:
            ttc = float(self.time_to_collision(evaluation, row, np.array([index]))[0])
        return Decision(self.accels[index].copy(), bool(ok), int(evaluation.feasible_count[row]),
                        time_to_collision_s=ttc, **fields)  # type: ignore[arg-type]

    def decide(self, position: Vec, velocity: Vec, target: Vec, obstacles: Spheres,
               neighbours: Spheres | None = None) -> Decision:
        """The single-vehicle selection of §2.2 (with §2.4 when neighbours are given)."""
        ev = self.evaluate(position, velocity, target, self.constraints(position, obstacles,
                                                                         neighbours))
        index, ok = self.choose(ev)
        return self.decision(ev, 0, int(index[0]), bool(ok[0]))


def _c(x: NDArray, dtype: type = np.float64) -> NDArray:  # type: ignore[type-arg]
    """``x`` as the kernels take it: C-contiguous, writeable, of one dtype (no copy when it
    already is). Another layout, or a read-only view, would compile another specialisation in
    the middle of a flight."""
    a = np.ascontiguousarray(x, dtype=dtype)
    return a if a.flags.writeable else a.copy()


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


def formation_labels(count: int, strategy: Strategy) -> NDArray[np.intp]:
    """One formation for all members; with ``independent`` each member is its own."""
    return np.arange(count) if strategy == "independent" else np.zeros(count, dtype=np.intp)


def members_as_seen(planner: Planner, members: FormationState, pos: Vec, vel: Vec) -> Spheres:
    """The members, already extrapolated (age 0); their age still grows the radius."""
    return Spheres(pos, vel, planner.params.radius_growth_mps * members.age_s, np.zeros(len(pos)))


def decide_formation(planner: Planner, members: FormationState, obstacles: Spheres,
                     strategy: Strategy) -> list[Decision]:
    """Decisions for every member of a formation, deterministically.

    Every process of a formation calls this on the same snapshot (every member's state at one
    common time, in one member order) and so reaches the same common acceleration without a
    negotiation round. Each member then checks the result against its own fresh state with
    :func:`confirm`. ``obstacles`` may hold other vehicles (``cooperative``).
    """
    pos, vel = _extrapolated(planner, members)
    labels = formation_labels(len(pos), strategy)
    spheres, visible = planner.scene(pos, vel, labels, members_as_seen(planner, members, pos, vel),
                                     labels, np.arange(len(pos)), obstacles)
    ev = planner.evaluate(pos, vel, members.target_ned_m, spheres, visible)
    index, ok = planner.choose(ev)
    return plan_formation(planner, ev, np.arange(len(pos)), (index, ok), members, pos, vel,
                          obstacles, strategy)


def evaluate_members(planner: Planner, members: FormationState, rows: Sequence[int],
                     obstacles: Spheres, strategy: Strategy = "keep"
                     ) -> list[tuple[NDArray[np.bool_], int, bool]]:
    """Members ``rows``' rows of :func:`decide_formation`'s evaluation, in one batch: each its
    feasible set on the snapshot (K booleans) and its own choice (candidate index, feasible).

    A row is what a member shares with the others (see :func:`decide_formation_shared`), so
    that no member evaluates every member's cones. The rows of a batch are independent, so a
    row is the same bits whether evaluated alone (``rows=[i]``) or with others; a batch pays
    the Python around one evaluation once (16 rows at 32 members: ~1.2 times one row).
    """
    pos, vel = _extrapolated(planner, members)
    labels = formation_labels(len(pos), strategy)
    r = np.asarray(rows, dtype=np.intp)
    spheres, visible = planner.scene(pos[r], vel[r], labels[r],
                                     members_as_seen(planner, members, pos, vel), labels, r,
                                     obstacles)
    ev = planner.evaluate(pos[r], vel[r], members.target_ned_m[r], spheres, visible)
    index, ok = planner.choose(ev)
    return [(ev.feasible[j], int(index[j]), bool(ok[j])) for j in range(len(r))]


def decide_formation_shared(planner: Planner, members: FormationState,
                            feasible: NDArray[np.bool_], own: list[tuple[int, bool]],
                            obstacles: Spheres, strategy: Strategy) -> list[Decision]:
    """:func:`decide_formation` from the members' shared rows (:func:`evaluate_members`):
    ``feasible`` (M, K), ``own`` each member's (index, feasible). Only the target costs (no
    cones) are computed here, so it costs a fraction of one member's evaluation. Same common
    accelerations, groups and parts as :func:`decide_formation` on the same rows; the
    decisions' times to collision are not known here (inf), which :func:`confirm` recomputes.
    """
    pos, vel = _extrapolated(planner, members)
    _, cost = planner._own(pos, vel, np.asarray(members.target_ned_m, dtype=float).reshape(-1, 3))
    m = len(pos)
    rows = np.asarray(feasible, dtype=bool).reshape(m, -1)
    ev = Evaluation(rows, rows, cost, pos, vel,
                    _Pairs(np.zeros(0, np.intp), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                           np.zeros(0, bool)), np.zeros(m + 1, dtype=np.intp),
                    rows.sum(axis=1))
    choice = (np.array([k for k, _ in own], dtype=np.intp), np.array([ok for _, ok in own]))
    return plan_formation(planner, ev, np.arange(m), choice, members, pos, vel, obstacles,
                          strategy)


def plan_formation(planner: Planner, ev: Evaluation, rows: NDArray[np.intp],
                   choice: tuple[NDArray[np.intp], NDArray[np.bool_]], members: FormationState,
                   pos: Vec, vel: Vec, obstacles: Spheres, strategy: Strategy) -> list[Decision]:
    """:func:`decide_formation` from an evaluation already made: member i is row ``rows[i]``
    of ``ev`` (so a simulator can evaluate every vehicle of every formation in one batch);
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
        engaged = engaged_obstacle(pos, vel, planner.relevant(pos.mean(axis=0), obstacles))
        if engaged is None:
            groups = [[i] for i in range(m)]
        else:
            v_next = vel + planner.accels[[k for k, _ in own]] * planner.params.decision_dt_s
            parts = [split_part(pos[i], v_next[i], pos.mean(axis=0), *engaged) for i in range(m)]
            groups = [[i for i in range(m) if parts[i] == part] for part in Part if part != Part.NONE]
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


def confirm(planner: Planner, decision: Decision, members: FormationState, i: int,
            position: Vec, velocity: Vec, obstacles: Spheres,
            strategy: Strategy = "keep") -> Decision:
    """Member ``i``'s own decision from the formation's, with its fresh state.

    The snapshot the formation decided on is a little old. A member flying alone decides again
    on its fresh state. A member of a group keeps the common acceleration while it is feasible
    for it now, nudged toward its slot (``shape_gain``) by the feasible candidate nearest to
    the common acceleration plus the correction; if the common acceleration is not feasible
    now, it avoids on its own (``formation_broken``) rather than follow the formation into a
    cone.
    """
    pos, vel = _extrapolated(planner, members)
    labels = formation_labels(len(pos), strategy)
    spheres, visible = planner.scene(np.asarray(position, dtype=float)[None], velocity, labels[i:i + 1],
                                     members_as_seen(planner, members, pos, vel), labels,
                                     np.array([i]), obstacles)
    ev = planner.evaluate(position, velocity, members.target_ned_m[i], spheres, visible)
    index, ok = planner.choose(ev)
    return confirm_evaluated(planner, decision, ev, 0, (int(index[0]), bool(ok[0])), members,
                             pos, vel, i)


def confirm_evaluated(planner: Planner, decision: Decision, ev: Evaluation, row: int,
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
    return (gain * (pos.mean(axis=0) + slot - position)
            + 2.0 * np.sqrt(gain) * (vel.mean(axis=0) - velocity))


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
        return int(np.lexsort((np.arange(len(total_cost)), np.where(everyone, total_cost, np.inf)))[0])
    return None


def engaged_obstacle(positions: Vec, velocities: Vec,
                     obstacles: Spheres) -> tuple[Vec, Vec] | None:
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
    return obstacles.centre_ned_m[n], obstacles.velocity_ned_mps[n]


def split_part(position: Vec, next_velocity: Vec, formation_centre: Vec, obstacle_centre: Vec,
               obstacle_velocity: Vec) -> Part:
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
