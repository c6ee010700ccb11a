"""The core's data types: its parameters, the spheres it avoids, a formation's state, and what
it decides. Plain frozen values, checked when built, so that a bad limit is refused where it is
declared and not found in the middle of a flight.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ._fence import Fence

__all__ = ["AvoidanceParams", "Decision", "FormationState", "MemberRow", "Part", "Spheres",
           "Strategy", "Vec"]

Vec = NDArray[np.float64]
Strategy = Literal["keep", "split", "independent"]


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
    #: Beyond the paper: a member of one's own formation is seen (§2.4) within
    #: ``max(d_th_m, relative speed x d_th_lead_s)`` (:func:`companion.kernels.neighbour_range_m`),
    #: so that a neighbour closing fast is seen while an airframe that lags its setpoints can
    #: still get out of its way (0: the paper's ``d_th_m`` alone).
    d_th_lead_s: float = 0.0
    #: Where the vehicles may fly horizontally (:class:`Fence`): no candidate's stopping path
    #: may leave it; ``None``: no fence.
    fence: Fence | None = None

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
        if min(self.radius_margin_m, self.radius_growth_mps, self.shape_gain, self.d_th_lead_s) < 0.0:
            problems.append("radius_margin_m, radius_growth_mps, shape_gain and d_th_lead_s must be >= 0")
        if self.target_point not in ("paper", "stopping"):
            problems.append("target_point must be 'paper' or 'stopping', "
                            f"got {self.target_point!r}")
        floor, ceiling = self.min_altitude_m, self.max_altitude_m
        if floor is not None and ceiling is not None and not floor < ceiling:
            problems.append(f"need min_altitude_m ({floor}) < max_altitude_m ({ceiling})")
        values = (self.v_min_mps, self.v_max_mps, self.decision_dt_s, self.detection_range_m,
                  self.d_safe_m, self.d_th_m, self.radius_margin_m, self.radius_growth_mps,
                  self.formation_release_m, self.d_th_lead_s, *self.accel_max_mps2,
                  *(x for x in (self.horizon_s, self.vehicle_horizon_s, floor, ceiling)
                    if x is not None))
        if not all(np.isfinite(values)):
            problems.append("every limit must be a finite number")
        if self.fence is not None and not isinstance(self.fence, Fence):
            problems.append(f"fence must be a Fence or None, got {type(self.fence).__name__}")
        if problems:
            raise ValueError("invalid avoidance parameters: " + "; ".join(problems))


@dataclass(frozen=True, slots=True)
class Spheres:
    """Spherical objects to avoid, in local NED: obstacles, or vehicles as obstacles.

    ``age_s`` is how old each observation is when the decision is made (the planner moves it
    forward by its age and grows its radius). ``cooperative`` marks other vehicles that avoid
    too: their cone is reciprocal (see :meth:`~companion.avoidance.Planner.evaluate`). Arrays
    are float64: centre (N, 3), velocity (N, 3), radius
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
    I = 1  # noqa: E741  (the paper's part I)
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


class MemberRow(NamedTuple):
    """One member's row of a formation's snapshot: what it shares so that no member evaluates
    every member's cones (see :func:`companion.avoidance.member_rows`)."""

    #: Which of the planner's candidate accelerations are feasible for this member (K,).
    feasible: NDArray[np.bool_]
    #: The member's own choice on the snapshot (a candidate index) ...
    index: int  # type: ignore[assignment]  # a NamedTuple field over tuple.index: the wire name
    #: ... and whether it is feasible (False: the least-bad one).
    ok: bool
