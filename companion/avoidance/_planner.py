"""One vehicle's planner: the collision cones (Eq. 2.6), the acceleration set A_u and the
selection (Eqs. 2.7-2.9), with the least-bad choice when nothing is feasible.

Every other layer (the formation's consensus, the splitting, the simulators) builds on
:class:`Planner`; the hot loops run compiled in :mod:`companion.kernels`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._types import AvoidanceParams, Decision, Spheres, Vec

__all__ = ["WRONG_SIDE_RADII", "Evaluation", "Planner", "acceleration_grid", "extrapolate",
           "in_cone", "time_to_collision"]

#: A cooperative vehicle's cone is widened to this many radii on the side it should not pass.
WRONG_SIDE_RADII = 2.0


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

    The way in for one vehicle is :meth:`decide`. The other methods are the pipeline's stages,
    in its order, for the formation layer and the simulators: which spheres count
    (:meth:`constraints` for one vehicle, :meth:`scene` for many at once: the two agree, see
    tests/core/test_spheres_agree.py), every candidate's feasibility and cost
    (:meth:`evaluate`), the choice (:meth:`choose`) and its report (:meth:`decision`).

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
        self._altitude_limited = (params.min_altitude_m is not None
                                  or params.max_altitude_m is not None)
        #: d of the floor and of the ceiling (+inf, -inf: none), as the kernels take them.
        self._limits_d = (np.inf if params.min_altitude_m is None else -params.min_altitude_m,
                          -np.inf if params.max_altitude_m is None else -params.max_altitude_m)
        self._extra_zero = params.accel_samples_per_axis % 2 == 0
        #: The geofence as the kernels take it (None: no fence).
        self._fence = self._fence_arrays(params)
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

    def neighbours_as_obstacles(self, position: Vec, neighbours: Spheres,
                                velocity: Vec | None = None) -> Spheres:
        """§2.4: neighbours nearer than ``d_th`` become spheres of radius ``d_safe``.

        With ``d_th_lead_s`` > 0 the range grows with each neighbour's speed relative to
        ``velocity`` (this vehicle's, then required): :meth:`near_neighbours`."""
        neighbours = extrapolate(neighbours, self.params)
        close = neighbours.select(self.near_neighbours(position, velocity, neighbours))
        return Spheres(close.centre_ned_m, close.velocity_ned_mps,
                       np.full(len(close), self.params.d_safe_m) + self.params.radius_margin_m
                       + (close.radius_m if len(close) else 0.0), close.age_s)

    def near_neighbours(self, position: Vec, velocity: Vec | None,
                        neighbours: Spheres) -> NDArray[np.bool_]:
        """Which (extrapolated) neighbours are seen: nearer than ``d_th``, or with
        ``d_th_lead_s`` > 0 than :func:`companion.kernels.neighbour_range_m` of their speed
        relative to ``velocity`` (as :meth:`scene`'s mask, term for term)."""
        p = self.params
        offset = neighbours.centre_ned_m - position
        if p.d_th_lead_s <= 0.0:
            near: NDArray[np.bool_] = np.linalg.norm(offset, axis=1) < p.d_th_m
            return near
        if velocity is None:
            raise ValueError("d_th_lead_s > 0: the neighbours' range needs this vehicle's "
                             "velocity (pass velocity=)")
        sq = (offset[:, 0] ** 2 + offset[:, 2] ** 2) + offset[:, 1] ** 2
        rel = neighbours.velocity_ned_mps - np.asarray(velocity, dtype=float).reshape(3)
        rel_sq = (rel[:, 0] ** 2 + rel[:, 2] ** 2) + rel[:, 1] ** 2
        reach = np.array([self._kernels.neighbour_range_m(p.d_th_m, p.d_th_lead_s, float(r))
                          for r in np.sqrt(rel_sq)])
        return np.asarray(sq < reach * reach, dtype=bool)

    def constraints(self, position: Vec, obstacles: Spheres,
                    neighbours: Spheres | None = None, velocity: Vec | None = None) -> Spheres:
        """Every sphere this vehicle must stay out of: seen obstacles and other vehicles (both
        at ``detection_range_m``, other vehicles cooperative) and near formation neighbours
        (``velocity``: this vehicle's, needed when ``d_th_lead_s`` > 0)."""
        spheres = self.relevant(position, obstacles)
        if neighbours is not None and len(neighbours):
            spheres = Spheres.concat(spheres, self.neighbours_as_obstacles(position, neighbours,
                                                                           velocity))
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
            np.concatenate([obs.radius_m, radius, radius]),
            cooperative=np.concatenate([obs.cooperative, np.zeros(w, bool), np.ones(w, bool)]))
        pos = np.asarray(position, dtype=float).reshape(-1, 3)
        # vehicle_horizon_s on whole matrices first, a little wide (the exact rule is
        # kernels.gather_pairs), so that only the vehicles near in time are gathered into pairs.
        visible = self._kernels.visibility(
            _c(pos), _c(np.asarray(velocity, dtype=float).reshape(-1, 3)), _c(formation, np.intp),
            _c(np.broadcast_to(self_index, len(pos)), np.intp), _c(obs.centre_ned_m),
            _c(obs.radius_m), _c(seen.centre_ned_m), _c(seen.velocity_ned_mps), _c(radius),
            _c(seen_formation, np.intp), p.detection_range_m, p.d_th_m,
            np.inf if p.vehicle_horizon_s is None else p.vehicle_horizon_s, self._reach_mps,
            p.d_th_lead_s)
        return spheres, visible

    def relevant_all(self, obstacles: Spheres) -> Spheres:
        """Obstacles extrapolated and inflated, for every position (range is tested per pair)."""
        obstacles = extrapolate(obstacles, self.params)
        return Spheres(obstacles.centre_ned_m, obstacles.velocity_ned_mps,
                       obstacles.radius_m + self.params.radius_margin_m,
                       cooperative=obstacles.cooperative)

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
        feasible, cost = self.limits_and_cost(pos, vel, tgt)
        pairs, starts = self._pairs(pos, vel, spheres, visible, prune)
        preferred = feasible.copy()
        if len(pairs) and p.horizon_s is None:  # the cones, on the candidates still feasible
            coeff, kind, widen = self._cone_coefficients(pairs)
            self._kernels.cone_feasible(_c(starts, np.intp), kind, coeff, widen, self._basis,
                                        feasible, preferred)
        elif len(pairs):
            blocked, wrong = self._cones(pairs, starts)
            feasible &= ~blocked
            preferred &= ~blocked & ~wrong
        return Evaluation(feasible, preferred, cost, pos, vel, pairs, starts,
                          np.count_nonzero(feasible, axis=1) if len(pos) > 1
                          else np.array([np.count_nonzero(feasible)]))

    def _own_limits_and_cost(self, pos: Vec, vel: Vec, tgt: Vec) -> tuple[NDArray[np.bool_], Vec]:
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

    # -- the geofence (docs/geofence.md) -------------------------------------------------------

    def _fence_arrays(self, params: AvoidanceParams) -> tuple | None:  # type: ignore[type-arg]
        """The fence's zones as :func:`companion.fence_kernels.fence_violation` takes them,
        with its kernels warmed up; None without a fence (then nothing of it is computed)."""
        #: The fence's margin, m (0 without a fence).
        self._fence_margin_m = 0.0 if params.fence is None else params.fence.margin_m
        if params.fence is None or not params.fence:
            return None
        from .. import fence_kernels
        fence_kernels.warm_up()
        self._fence_kernels = fence_kernels
        return params.fence.packed()

    def fence_violation(self, pos: Vec, vel: Vec) -> Vec:
        """Metres by which each candidate's stopping path of V vehicles comes nearer than the
        fence's margin to its edge, beyond where the vehicle already is: (V, K), zero without
        a fence (:func:`companion.fence_kernels.fence_violation`, where the path is)."""
        pos, vel = _c(np.reshape(pos, (-1, 3))), _c(np.reshape(vel, (-1, 3)))
        n, k = self.params.accel_samples_per_axis, len(self.accels)
        if self._fence is None:
            return np.zeros((len(pos), k))
        from ._fence import FENCE_PATH_SAMPLES
        grid = self._fence_kernels.fence_violation(
            pos, vel, _c(self._ax_dt[:2]), self._extra_zero, self.params.decision_dt_s,
            float(self._brake_mps2[0]), float(self._brake_mps2[1]), self._fence_margin_m,
            FENCE_PATH_SAMPLES, *self._fence)
        tensor = np.broadcast_to(grid[:, :n, :n, None], (len(pos), n, n, n)).reshape(len(pos), -1)
        if not self._extra_zero:
            return np.ascontiguousarray(tensor)
        return np.concatenate([tensor, grid[:, n, n, None]], axis=1)

    def limits_and_cost(self, pos: Vec, vel: Vec, tgt: Vec) -> tuple[NDArray[np.bool_], Vec]:
        """Speed, altitude and fence limits, and the target cost, of every candidate: two
        (V, K). The fence is tested only when there is one (:meth:`fence_violation`)."""
        ok, cost = self._own_limits_and_cost(pos, vel, tgt)
        if self._fence is not None:
            from ._fence import FENCE_PATH_SAMPLES
            self._fence_kernels.fence_feasible(
                ok, _c(np.reshape(pos, (-1, 3))), _c(np.reshape(vel, (-1, 3))),
                _c(self._ax_dt[:2]), self._extra_zero, self.params.decision_dt_s,
                float(self._brake_mps2[0]), float(self._brake_mps2[1]),
                self._fence_margin_m, FENCE_PATH_SAMPLES, *self._fence)
        return ok, cost

    def _least_bad_fenced(self, evaluation: Evaluation, rows: NDArray[np.intp]) -> NDArray[np.intp]:
        """:meth:`least_bad` with a fence: the least violation of the altitude limits and the
        fence together (metres, summed), then the same order as without one. Candidates
        whose violation is above the row's least are given a time to collision of -inf, last
        in the kernel's order, so that its order decides among the least violating."""
        p, ev = self.params, evaluation
        n, extra = p.accel_samples_per_axis, self._extra_zero
        out = np.empty(len(rows), dtype=np.intp)
        for i, row in enumerate(np.asarray(rows, dtype=np.intp)):
            pos, vel = ev.position[row:row + 1], ev.velocity[row:row + 1]
            violation = self.fence_violation(pos, vel)[0]
            if self._altitude_limited:
                vertical = self._vertical_violation(pos, vel)[0]
                per = np.tile(vertical[:n], n * n)
                violation = violation + (np.concatenate([per, vertical[n:]]) if extra else per)
            ttc = np.array(self.time_to_collision(ev, int(row)), dtype=float)
            ttc[violation > violation.min()] = -np.inf
            out[i] = self._kernels.least_bad(_c(vel[0]), self._a_dt, n, p.v_max_mps, p.v_min_mps,
                                             np.zeros(n + extra), _c(ttc), _c(ev.cost[row]))
        return out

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
            index[~ok] = self.least_bad_rows(ev, np.flatnonzero(~ok))
        return index, ok

    def nearest_feasible(self, feasible: NDArray[np.bool_], wanted: Vec, cost: Vec) -> int:
        """The feasible candidate nearest the acceleration ``wanted``, ties to the least
        ``cost``, then the lower index (:func:`kernels.nearest_feasible`); -1: none."""
        return int(self._kernels.nearest_feasible(_c(feasible, bool), self.accels,
                                                  _c(wanted), _c(cost)))

    def least_bad(self, evaluation: Evaluation, row: int) -> int:
        """No feasible candidate: the ground and ceiling first (the least altitude violation),
        then the latest predicted collision, the least speed-limit violation, the target."""
        if self._fence is not None:
            return int(self._least_bad_fenced(evaluation, np.array([row]))[0])
        p = self.params
        pos, vel = evaluation.position[row:row + 1], evaluation.velocity[row:row + 1]
        vertical = (self._vertical_violation(pos, vel)[0] if self._altitude_limited
                    else np.zeros(p.accel_samples_per_axis + self._extra_zero))
        return self._kernels.least_bad(_c(vel[0]), self._a_dt, p.accel_samples_per_axis,
                                       p.v_max_mps, p.v_min_mps, vertical,
                                       self.time_to_collision(evaluation, row),
                                       _c(evaluation.cost[row]))

    def least_bad_rows(self, evaluation: Evaluation, rows: NDArray[np.intp]) -> NDArray[np.intp]:
        """:meth:`least_bad` of each of ``rows``, in one compiled call."""
        if self._fence is not None:
            return self._least_bad_fenced(evaluation, rows)
        p = self.params
        ev = evaluation
        pos, vel = ev.position[rows], ev.velocity[rows]
        vertical = (self._vertical_violation(pos, vel) if self._altitude_limited
                    else np.zeros((len(rows), p.accel_samples_per_axis + self._extra_zero)))
        pairs = ev.pairs
        return self._kernels.least_bad_rows(
            _c(rows, np.intp), _c(ev.starts, np.intp), _c(pairs.offset), _c(pairs.rel),
            _c(pairs.radius), np.where(pairs.cooperative, 0.5, 1.0), ev.velocity, self._a_dt,
            p.accel_samples_per_axis, p.v_max_mps, p.v_min_mps, _c(vertical),
            np.inf if p.horizon_s is None else p.horizon_s, _c(ev.cost))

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
                                                                         neighbours, velocity))
        index, ok = self.choose(ev)
        return self.decision(ev, 0, int(index[0]), bool(ok[0]))


def _c(x: NDArray, dtype: type = np.float64) -> NDArray:  # type: ignore[type-arg]
    """``x`` as the kernels take it: C-contiguous, writeable, of one dtype (no copy when it
    already is). Another layout, or a read-only view, would compile another specialisation in
    the middle of a flight."""
    a: NDArray = np.ascontiguousarray(x, dtype=dtype)  # type: ignore[type-arg]
    return a if a.flags.writeable else a.copy()

