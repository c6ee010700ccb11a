"""The geofence: where the vehicles may fly, horizontally, as a constraint of the selection.

A fence is zones in the fleet's local frame (north, east metres; a zone is a prism of every
height): inclusion polygons and circles (the vehicle must stay inside at least one of them,
when there is any, as PX4 reads several inclusion zones) and exclusion polygons and circles
(it must stay out of every one). Like the floor and the ceiling, it makes a candidate
acceleration infeasible when the candidate's stopping path comes nearer than ``margin_m`` to
the edge of where the vehicle may be (:meth:`companion.avoidance.Planner.limits_and_cost`; the
compiled test is :func:`companion.kernels.fence_violation`).

Plain frozen values of tuples (not arrays): the fence is part of
:class:`~companion.avoidance.AvoidanceParams`, whose ``repr`` is what a formation's decision
digest starts with, and a tuple's ``repr`` is every number (an array's is abbreviated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["FENCE_PATH_SAMPLES", "Circle", "Fence", "Polygon"]

#: Instants of the braking part of a stopping path at which the fence is tested (evenly in
#: time, the stopping point last). Between two instants the path is covered by the gap rule
#: of :func:`companion.kernels.fence_violation`, so more samples only make it less cautious.
FENCE_PATH_SAMPLES = 16
#: Most vertices in one polygon: the self-intersection check is quadratic in them.
MAX_VERTICES = 1000

Polygon = tuple[tuple[float, float], ...]


@dataclass(frozen=True, slots=True)
class Circle:
    """A circular zone: centre (north, east m) and radius (m)."""

    centre_ne_m: tuple[float, float]
    radius_m: float


@dataclass(frozen=True, slots=True)
class Fence:
    """Inclusion and exclusion zones, local NED north/east metres; checked when built.

    ``ValueError`` names the zone (``inclusion[0]``, ``exclusion_circles[2]``) and what is
    wrong: a non-finite number, fewer than 3 vertices, a polygon whose edges cross, a radius
    that is not positive.
    """

    inclusion: tuple[Polygon, ...] = ()
    exclusion: tuple[Polygon, ...] = ()
    inclusion_circles: tuple[Circle, ...] = ()
    exclusion_circles: tuple[Circle, ...] = ()
    #: No stopping path may come nearer than this to the edge of the allowed area (m).
    margin_m: float = 1.0

    def __post_init__(self) -> None:
        def poly(p: object) -> Polygon:
            return tuple((float(n), float(e)) for n, e in p)  # type: ignore[attr-defined]

        def circ(c: object) -> Circle:
            c = c if isinstance(c, Circle) else Circle(*c)  # type: ignore[misc]
            return Circle((float(c.centre_ne_m[0]), float(c.centre_ne_m[1])), float(c.radius_m))

        try:
            for name, convert in (("inclusion", poly), ("exclusion", poly),
                                  ("inclusion_circles", circ), ("exclusion_circles", circ)):
                object.__setattr__(self, name, tuple(convert(z) for z in getattr(self, name)))
            object.__setattr__(self, "margin_m", float(self.margin_m))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"invalid fence: a zone is not numbers ({exc}); polygons are "
                             f"lists of [north, east] pairs, circles a centre and a "
                             f"radius") from exc
        problems = self.problems()
        if problems:
            raise ValueError("invalid fence: " + "; ".join(problems))

    def problems(self) -> list[str]:
        """What is wrong with the zones, each naming its zone (empty: none)."""
        problems = []
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0.0):
            problems.append(f"margin_m must be a finite number >= 0, got {self.margin_m}")
        for name in ("inclusion", "exclusion"):
            for i, polygon in enumerate(getattr(self, name)):
                if (why := polygon_problem(polygon)) is not None:
                    problems.append(f"{name}[{i}]: {why}")
        for name in ("inclusion_circles", "exclusion_circles"):
            for i, c in enumerate(getattr(self, name)):
                if not (all(map(math.isfinite, c.centre_ne_m)) and math.isfinite(c.radius_m)
                        and c.radius_m > 0.0):
                    problems.append(f"{name}[{i}]: need a finite centre and a finite radius "
                                    f"> 0, got {list(c.centre_ne_m)}, {c.radius_m}")
        return problems

    def __bool__(self) -> bool:
        return bool(self.inclusion or self.exclusion or self.inclusion_circles
                    or self.exclusion_circles)

    def clearance_m(self, points_ne_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Signed horizontal distance of each point (N, 2) to the edge of the allowed area:
        positive inside it (outside every exclusion zone and, when there are inclusion zones,
        inside one of them), negative outside; +inf for a fence without zones.

        The same rule as the compiled :func:`companion.kernels.fence_violation` (a test holds
        the two together); used where a point is checked once (a waypoint, a vehicle's own
        position), not per candidate.
        """
        pts = np.asarray(points_ne_m, dtype=float).reshape(-1, 2)
        inside = np.full(len(pts), -np.inf)
        out = np.full(len(pts), np.inf)
        for polygon in self.inclusion:
            inside = np.maximum(inside, _polygon_signed(pts, polygon))
        for c in self.inclusion_circles:
            inside = np.maximum(inside, c.radius_m - np.hypot(*(pts - c.centre_ne_m).T))
        for polygon in self.exclusion:
            out = np.minimum(out, -_polygon_signed(pts, polygon))
        for c in self.exclusion_circles:
            out = np.minimum(out, np.hypot(*(pts - c.centre_ne_m).T) - c.radius_m)
        if self.inclusion or self.inclusion_circles:
            out = np.minimum(out, inside)
        return out

    def outside_reason(self, position_ned_m: object, what: str = "the position") -> str | None:
        """Why ``position_ned_m`` (north, east, down) is outside the allowed area, or None."""
        p = np.asarray(position_ned_m, dtype=float).reshape(-1)[:2]
        c = float(self.clearance_m(p[None])[0])
        if c >= 0.0:
            return None
        return (f"{what} {p.tolist()} (north, east m) is {-c:.1f} m outside the fence "
                f"(outside every inclusion zone or inside an exclusion zone)")

    def packed(self) -> tuple[NDArray[np.float64], NDArray[np.intp], NDArray[np.bool_],
                              NDArray[np.float64], NDArray[np.bool_]]:
        """The zones as the kernel takes them: every polygon's vertices (P, 2), where polygon
        z's are ``starts[z]:starts[z + 1]``, which polygons are inclusions; circles (C, 3:
        north, east, radius) and which are inclusions."""
        polygons = [*self.inclusion, *self.exclusion]
        verts = np.array([v for p in polygons for v in p], dtype=float).reshape(-1, 2)
        starts = np.concatenate([[0], np.cumsum([len(p) for p in polygons])]).astype(np.intp)
        poly_in = np.array([True] * len(self.inclusion) + [False] * len(self.exclusion),
                           dtype=bool)
        circles = [*self.inclusion_circles, *self.exclusion_circles]
        circ = np.array([(*c.centre_ne_m, c.radius_m) for c in circles],
                        dtype=float).reshape(-1, 3)
        circ_in = np.array([True] * len(self.inclusion_circles)
                           + [False] * len(self.exclusion_circles), dtype=bool)
        return verts, starts, poly_in, circ, circ_in


def polygon_problem(polygon: Polygon) -> str | None:
    """Why ``polygon`` (north, east vertices, not closed: the last joins the first) is no
    simple polygon, or None: a non-finite vertex, fewer than 3 or more than
    :data:`MAX_VERTICES` vertices, no area, or two edges that cross or touch (other than
    neighbours at their shared vertex)."""
    v = np.asarray(polygon, dtype=float).reshape(-1, 2)
    if not np.isfinite(v).all():
        return "every vertex must be two finite numbers (north, east m)"
    if not 3 <= len(v) <= MAX_VERTICES:
        return f"need 3 to {MAX_VERTICES} vertices, got {len(v)}"
    a, b = v, np.roll(v, -1, axis=0)
    n = len(v)
    i, j = np.triu_indices(n, k=1)
    keep = (j - i > 1) & ~((i == 0) & (j == n - 1))  # neighbours share a vertex
    i, j = i[keep], j[keep]
    if len(i):
        p1, p2, q1, q2 = a[i], b[i], a[j], b[j]
        d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
        d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
        crossing = (d1 * d2 <= 0) & (d3 * d4 <= 0)
        # collinear edges (all four crosses zero) cross only where their spans overlap
        collinear = (d1 == 0) & (d2 == 0)
        overlap = ((np.maximum(np.minimum(p1, p2), np.minimum(q1, q2))
                    <= np.minimum(np.maximum(p1, p2), np.maximum(q1, q2))).all(axis=1))
        hit = np.flatnonzero(np.where(collinear, overlap, crossing))
        if len(hit):
            k = hit[0]
            return (f"edges {i[k]}-{(i[k] + 1) % n} and {j[k]}-{(j[k] + 1) % n} cross: the "
                    f"polygon must not intersect itself (list the vertices in order around it)")
    if len(np.unique(v, axis=0)) != n:
        return "a vertex is repeated"
    area = 0.5 * float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]))
    if abs(area) < 1e-9:
        return "the vertices enclose no area (all on one line)"
    return None


def _cross(o: NDArray[np.float64], a: NDArray[np.float64],
           b: NDArray[np.float64]) -> NDArray[np.float64]:
    return (a[:, 0] - o[:, 0]) * (b[:, 1] - o[:, 1]) - (a[:, 1] - o[:, 1]) * (b[:, 0] - o[:, 0])


def _polygon_signed(pts: NDArray[np.float64], polygon: Polygon) -> NDArray[np.float64]:
    """Distance of each point to the polygon's edges, positive inside (crossing number)."""
    a = np.asarray(polygon, dtype=float)
    b = np.roll(a, -1, axis=0)
    ab = b - a
    ap = pts[:, None, :] - a[None]  # (N, E, 2)
    t = np.clip(np.einsum("nej,ej->ne", ap, ab) / np.einsum("ej,ej->e", ab, ab), 0.0, 1.0)
    d = np.sqrt(((ap - t[..., None] * ab[None]) ** 2).sum(axis=2)).min(axis=1)
    x, y = pts[:, 0, None], pts[:, 1, None]
    straddle = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = ab[None, :, 0] * (y - a[None, :, 1]) / ab[None, :, 1] + a[None, :, 0]
    inside = (np.count_nonzero(straddle & (x < x_cross), axis=1) % 2) == 1
    return np.where(inside, d, -d)
