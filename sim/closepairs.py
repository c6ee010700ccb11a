"""Which points of a crowd are near each other: a uniform grid, compiled (numba).

Why: judging a flight of M vehicles pair by pair costs M²/2 pairs at every step (500,000 at
M = 1000, over a thousand steps), when only the pairs near each other can come closer than
``d_safe`` or be a vehicle's nearest. :func:`close_pairs` gives, for one step, every pair
nearer than a radius (and possibly a few more, never fewer): the callers then measure those
pairs exactly as before, and bound what the others could have done.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["close_pairs"]


@njit(cache=True, nogil=True, error_model="numpy")
def _close_pairs(points: NDArray[np.float64], radius_m: float) -> tuple[NDArray[np.intp],
                                                                      NDArray[np.intp]]:
    m = points.shape[0]
    ok = np.empty(m, dtype=np.bool_)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(m):
        ok[i] = (np.isfinite(points[i, 0]) and np.isfinite(points[i, 1])
                 and np.isfinite(points[i, 2]))
        if ok[i]:
            for a in range(3):
                lo[a] = min(lo[a], points[i, a])
                hi[a] = max(hi[a], points[i, a])
    if not ok.any():
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    extent = max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])
    cell = max(radius_m, extent / 64.0, 1e-9)  # at most 65 cells a side
    dims = np.empty(3, dtype=np.intp)
    for a in range(3):
        dims[a] = int((hi[a] - lo[a]) / cell) + 1
    key = np.full(m, -1, dtype=np.intp)
    counts = np.zeros(dims[0] * dims[1] * dims[2] + 1, dtype=np.intp)
    for i in range(m):
        if ok[i]:
            c = np.empty(3, dtype=np.intp)
            for a in range(3):
                c[a] = min(int((points[i, a] - lo[a]) / cell), dims[a] - 1)
            key[i] = (c[0] * dims[1] + c[1]) * dims[2] + c[2]
            counts[key[i] + 1] += 1
    for c in range(counts.shape[0] - 1):
        counts[c + 1] += counts[c]
    order = np.empty(int(counts[-1]), dtype=np.intp)
    fill = counts[:-1].copy()
    for i in range(m):
        if ok[i]:
            order[fill[key[i]]] = i
            fill[key[i]] += 1
    span = int(math.ceil(radius_m / cell))
    r_sq = radius_m * radius_m
    out_i, out_j = [], []
    for i in range(m):
        if not ok[i]:
            continue
        ci = np.empty(3, dtype=np.intp)
        for a in range(3):
            ci[a] = min(int((points[i, a] - lo[a]) / cell), dims[a] - 1)
        for x in range(max(ci[0] - span, 0), min(ci[0] + span, dims[0] - 1) + 1):
            for y in range(max(ci[1] - span, 0), min(ci[1] + span, dims[1] - 1) + 1):
                for z in range(max(ci[2] - span, 0), min(ci[2] + span, dims[2] - 1) + 1):
                    c = (x * dims[1] + y) * dims[2] + z
                    for q in range(counts[c], counts[c + 1]):
                        j = order[q]
                        if j <= i:
                            continue
                        dx = points[j, 0] - points[i, 0]
                        dy = points[j, 1] - points[i, 1]
                        dz = points[j, 2] - points[i, 2]
                        if dx * dx + dy * dy + dz * dz < r_sq:
                            out_i.append(i)
                            out_j.append(j)
    return np.array(out_i, dtype=np.intp), np.array(out_j, dtype=np.intp)


def close_pairs(points_m: NDArray[np.float64], radius_m: float) -> tuple[NDArray[np.intp],
                                                                       NDArray[np.intp]]:
    """Pairs ``i < j`` of the (M, 3) points nearer than ``radius_m`` (rows with a NaN: none),
    sorted by ``i`` then ``j``.

    Exact up to rounding: a pair whose squared distance, summed here in one order, is below
    ``radius_m²``; callers that need every pair below some distance ask for a little more (a
    millimetre does)."""
    i, j = _close_pairs(np.ascontiguousarray(points_m, dtype=np.float64), float(radius_m))
    order = np.lexsort((j, i))
    return i[order], j[order]
