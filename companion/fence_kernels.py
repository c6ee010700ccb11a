"""The geofence's hot loop, compiled with numba like :mod:`companion.kernels`: pure, arrays in
and out, cached on disk.

A module of its own so that a planner without a fence never compiles or loads it
(:class:`companion.avoidance.Planner` warms it up only when its parameters hold a fence), and
so that the fence adds nothing to the path of a decision without one.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["clearance", "fence_feasible", "fence_violation", "warm_up"]

_kernel = njit(cache=True, nogil=True, error_model="numpy")
_inline = njit(cache=True, inline="always", error_model="numpy")
_warm_s: float | None = None


@_inline
def _clearance(x: float, y: float, verts: NDArray[np.float64], starts: NDArray[np.intp],
               poly_in: NDArray[np.bool_], circ: NDArray[np.float64],
               circ_in: NDArray[np.bool_]) -> float:
    """Signed distance of (north ``x``, east ``y``) to the edge of the fence's allowed area,
    positive inside: :meth:`companion.avoidance.Fence.clearance_m` for one point."""
    inside, out, has_in = -np.inf, np.inf, False
    for z in range(starts.shape[0] - 1):
        lo, hi = starts[z], starts[z + 1]
        d, odd = np.inf, False
        for e in range(lo, hi):
            ax, ay = verts[e, 0], verts[e, 1]
            nxt = e + 1 if e + 1 < hi else lo
            bx, by = verts[nxt, 0], verts[nxt, 1]
            ex, ey = bx - ax, by - ay
            px, py = x - ax, y - ay
            t = min(max((px * ex + py * ey) / (ex * ex + ey * ey), 0.0), 1.0)
            qx, qy = px - t * ex, py - t * ey
            d = min(d, math.sqrt(qx * qx + qy * qy))
            if (ay > y) != (by > y) and x < ex * (y - ay) / ey + ax:
                odd = not odd
        signed = d if odd else -d
        if poly_in[z]:
            inside, has_in = max(inside, signed), True
        else:
            out = min(out, -signed)
    for c in range(circ.shape[0]):
        signed = circ[c, 2] - math.sqrt((x - circ[c, 0]) ** 2 + (y - circ[c, 1]) ** 2)
        if circ_in[c]:
            inside, has_in = max(inside, signed), True
        else:
            out = min(out, -signed)
    return min(out, inside) if has_in else out


@_kernel
def clearance(points: NDArray[np.float64], verts: NDArray[np.float64],
              starts: NDArray[np.intp], poly_in: NDArray[np.bool_], circ: NDArray[np.float64],
              circ_in: NDArray[np.bool_]) -> NDArray[np.float64]:
    """:func:`_clearance` of each point (N, 2): what the tests hold against numpy's."""
    out = np.empty(points.shape[0])
    for p in range(points.shape[0]):
        out[p] = _clearance(points[p, 0], points[p, 1], verts, starts, poly_in, circ, circ_in)
    return out


@_kernel
def fence_violation(pos: NDArray[np.float64], vel: NDArray[np.float64],
                    ax_dt: NDArray[np.float64], own: bool, dt: float, brake_n: float,
                    brake_e: float, margin: float, samples: int, verts: NDArray[np.float64],
                    starts: NDArray[np.intp], poly_in: NDArray[np.bool_],
                    circ: NDArray[np.float64], circ_in: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Metres by which each candidate's stopping path comes nearer than ``margin`` to the edge
    of the fence's allowed area, beyond where the vehicle already is: (V, n', n') by north and
    east sample (a fence is a prism: the down sample does not matter), n' = n, plus the
    vehicle's own velocity last when ``own`` (the zero candidate of an even grid).

    The stopping path is the altitude limits' (:func:`companion.kernels.vertical_violation`):
    the next position by the trapezoid rule, then braking at full deceleration on each axis.
    It is tested at the next position and at ``samples`` instants evenly in time up to the
    slowest candidate's stop (the last is every candidate's stopping point). Between two
    tested points the path is at most (its speed bound) x (their time apart) long, and a
    distance changes no faster than the point moves, so each tested point must clear the
    margin by half that length too (its *gap*): then the whole path clears it. The reference
    is the vehicle's own position's violation of the bare margin, so a vehicle already near or
    outside the edge may fly anything that does not make it worse, as one below the floor may
    climb.

    Exactly zero, untested, for a vehicle whose position clears the margin by more than any
    candidate's path can travel plus the largest gap (the fence is far).
    """
    n = ax_dt.shape[1]
    size = n + 1 if own else n
    out = np.zeros((pos.shape[0], size, size))
    work = _work(samples, size)
    for v in range(pos.shape[0]):
        _vehicle(pos[v], vel[v], ax_dt, own, dt, brake_n, brake_e, margin, samples, verts,
                 starts, poly_in, circ, circ_in, work, out[v])
    return out


@_kernel
def fence_feasible(ok: NDArray[np.bool_], pos: NDArray[np.float64], vel: NDArray[np.float64],
                   ax_dt: NDArray[np.float64], own: bool, dt: float, brake_n: float,
                   brake_e: float, margin: float, samples: int, verts: NDArray[np.float64],
                   starts: NDArray[np.intp], poly_in: NDArray[np.bool_],
                   circ: NDArray[np.float64], circ_in: NDArray[np.bool_]) -> None:
    """Clear ``ok`` (V, K: the candidate grid, north slowest, the own velocity last when
    ``own``) where :func:`fence_violation` is not zero; a vehicle far from the fence costs one
    clearance."""
    n = ax_dt.shape[1]
    size = n + 1 if own else n
    grid = np.zeros((size, size))
    work = _work(samples, size)
    for v in range(pos.shape[0]):
        if not _vehicle(pos[v], vel[v], ax_dt, own, dt, brake_n, brake_e, margin, samples,
                        verts, starts, poly_in, circ, circ_in, work, grid):
            continue
        row = ok[v]
        for i in range(n):
            for j in range(n):
                if grid[i, j] > 0.0:
                    base = (i * n + j) * n
                    for m in range(n):
                        row[base + m] = False
        if own and grid[n, n] > 0.0:
            row[n * n * n] = False


@_inline
def _work(samples: int, size: int) -> tuple:  # type: ignore[type-arg]
    return (np.empty((samples + 1, size)), np.empty((samples + 1, size)), np.empty(size),
            np.empty(size))


@_inline
def _vehicle(pos: NDArray[np.float64], vel: NDArray[np.float64], ax_dt: NDArray[np.float64],
             own: bool, dt: float, brake_n: float, brake_e: float, margin: float, samples: int,
             verts: NDArray[np.float64], starts: NDArray[np.intp], poly_in: NDArray[np.bool_],
             circ: NDArray[np.float64], circ_in: NDArray[np.bool_], work: tuple,  # type: ignore[type-arg]
             out: NDArray[np.float64]) -> bool:
    """One vehicle's :func:`fence_violation` into ``out`` (n', n'); False (``out`` untouched)
    when the fence is out of its reach, so that every violation is zero."""
    xs, ys, sp_n, sp_e = work
    n = ax_dt.shape[1]
    size = n + 1 if own else n
    b_min = min(brake_n, brake_e)
    reach_n, reach_e = 0.0, 0.0
    for i in range(n):
        reach_n, reach_e = max(reach_n, abs(ax_dt[0, i])), max(reach_e, abs(ax_dt[1, i]))
    reach = math.sqrt(reach_n * reach_n + reach_e * reach_e)
    now = _clearance(pos[0], pos[1], verts, starts, poly_in, circ, circ_in)
    speed = math.sqrt(vel[0] ** 2 + vel[1] ** 2)
    fastest = speed + reach
    step_s = fastest / b_min / samples
    travel = fastest * dt + fastest * fastest / (2.0 * b_min)
    if now - travel - 0.5 * fastest * max(dt, step_s) > margin:
        return False
    base = max(margin - now, 0.0)
    for a in range(2):
        brake = brake_n if a == 0 else brake_e
        pts, sp = (xs, sp_n) if a == 0 else (ys, sp_e)
        for i in range(size):
            vn = vel[a] + (ax_dt[a, i] if i < n else 0.0)
            sp[i] = vn
            nxt = pos[a] + 0.5 * (vel[a] + vn) * dt
            stop_s = abs(vn) / brake
            sign = 1.0 if vn >= 0.0 else -1.0
            for s in range(samples + 1):
                t = min(s * step_s, stop_s)
                pts[s, i] = nxt + vn * t - sign * 0.5 * brake * t * t
    for i in range(size):
        for j in range(size):
            speed_next = math.sqrt(sp_n[i] ** 2 + sp_e[j] ** 2)
            worst = 0.0
            for s in range(samples + 1):
                gap = 0.5 * speed_next * step_s
                if s == 0:  # and the step from here to the next position
                    gap = max(gap, 0.5 * max(speed, speed_next) * dt)
                c = _clearance(xs[s, i], ys[s, j], verts, starts, poly_in, circ, circ_in)
                worst = max(worst, margin + gap - c)
            out[i, j] = max(worst - base, 0.0)
    return True


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel here once per process; returns the
    seconds that first time took."""
    global _warm_s
    if _warm_s is not None:
        return _warm_s
    start = time.perf_counter()
    three = np.zeros((1, 3))
    verts, starts = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]]), np.array([0, 3])
    yes, circ = np.ones(1, bool), np.array([[0.0, 0.0, 1.0]])
    fence_violation(three, three, np.zeros((3, 2)), True, 0.1, 1.0, 1.0, 1.0, 2, verts, starts,
                    yes, circ, yes)
    fence_feasible(np.ones((1, 9), bool), three, three, np.zeros((3, 2)), True, 0.1, 1.0, 1.0,
                   1.0, 2, verts, starts, yes, circ, yes)
    clearance(np.zeros((1, 2)), verts, starts, yes, circ, yes)
    _warm_s = time.perf_counter() - start
    return _warm_s
