"""The avoidance core's hot loops, compiled (numba): candidate grid x cones, nothing else.

Why compiled: numpy evaluates a cone on all K candidates as whole (P, K) temporaries and pays
~2-5 µs per call on small arrays, which one decision makes ~150 of; measured in the README
("Cost of a decision"), numpy alone stays ~2x above the decision targets. These loops fuse
the per-candidate work (no temporaries) and the per-pair pruning (one call, not forty).

The maths is :mod:`companion.avoidance`'s, line for line, and gives the same bits:

- float32 cone products are fused multiply-adds over the basis ``[a·Δt, 1, |a·Δt|²]`` in that
  order, which is what OpenBLAS's sgemm computes for numpy's ``coeff @ basis`` (checked
  bit for bit by benchmarks/check_same_choice.py); here the order is written down, so every
  machine computes the same bits whatever its BLAS;
- float64 sums over three axes keep numpy's order (written out per function).

No I/O, no state; every function is pure. :func:`warm_up` compiles (or loads from numba's
cache, ``cache=True``) every kernel on tiny inputs, so that the first decision of a flight
is not delayed by compilation. NaN compares false here as in numpy, so the input checks
upstream (companion/link.py, the bus schema, scenario files) remain what keeps NaN out.
"""

from __future__ import annotations

import math
import time

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic
from numpy.typing import NDArray

__all__ = ["choose_rows", "cone_flags", "keep_pairs", "min_time_to_collision", "own_grid",
           "warm_up"]

_KIND_PLAIN, _KIND_SIDED = 0, 1


@intrinsic
def _fma32(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """a·b + c rounded once (float32): LLVM's fma, exact on every target."""
    sig = types.float32(types.float32, types.float32, types.float32)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.fma(*args)
    return sig, codegen


@njit(cache=True, inline="always")
def _dot5(coeff: NDArray[np.float32], row: int, basis: NDArray[np.float32], k: int) -> float:
    r = coeff[row, 0] * basis[0, k]
    for j in range(1, 5):
        r = _fma32(coeff[row, j], basis[j, k], r)
    return r


@njit(cache=True, nogil=True)
def cone_flags(vehicle: NDArray[np.intp], kind: NDArray[np.int8], coeff: NDArray[np.float32],
               widen: NDArray[np.float32], basis: NDArray[np.float32], blocked: NDArray[np.bool_],
               wrong: NDArray[np.bool_]) -> None:
    """OR each pair's cone into its vehicle's rows of ``blocked`` and ``wrong`` (V, K).

    ``coeff`` (3P, 5): pair p's rows 3p, 3p+1, 3p+2. A plain pair (kind 0): closing ``w·l`` and
    ``|w|²·max(|l|² - r², 0)``; inside when ``(w·l)|w·l|`` exceeds the second. A sided pair
    (kind 1, :meth:`companion.avoidance.Planner._sided_cones`): ``w_l·tan β``, ``w_right``,
    credited ``w_up``; inside when ``(w_l tan β)|w_l tan β| > w_right² + max(w_up, 0)²``, on
    the wrong side when also ``w_right <= 0`` and that holds with the cone widened by
    ``widen[p]``.
    """
    k_count = basis.shape[1]
    for p in range(len(vehicle)):
        v = vehicle[p]
        r0, r1, r2 = 3 * p, 3 * p + 1, 3 * p + 2
        if kind[p] == _KIND_PLAIN:
            for k in range(k_count):
                closing = _dot5(coeff, r0, basis, k)
                if abs(closing) * closing > _dot5(coeff, r1, basis, k):
                    blocked[v, k] = True
        else:
            w = widen[p]
            for k in range(k_count):
                along = _dot5(coeff, r0, basis, k)
                w_right = _dot5(coeff, r1, basis, k)
                w_up = max(_dot5(coeff, r2, basis, k), np.float32(0.0))
                signed = abs(along) * along
                perp = w_right * w_right + w_up * w_up
                if signed > perp:
                    blocked[v, k] = True
                if w_right <= 0.0 and signed * w > perp:
                    wrong[v, k] = True


@njit(cache=True, nogil=True)
def min_time_to_collision(offset: NDArray[np.float64], rel: NDArray[np.float64],
                          radius: NDArray[np.float64], factor: NDArray[np.float64],
                          a_dt: NDArray[np.float64], horizon_s: float) -> NDArray[np.float64]:
    """Smallest time to collision over the pairs, per candidate ``rel + a_dt[k]``: (K,).

    :func:`companion.avoidance.time_to_collision` per pair, times ``factor`` (0.5 for a
    cooperative pair), inf beyond ``horizon_s`` (inf: no horizon). Sums as ``(x + z) + y``,
    numpy's order over three axes.
    """
    k_count = a_dt.shape[0]
    out = np.full(k_count, np.inf)
    for p in range(offset.shape[0]):
        lx, ly, lz = offset[p, 0], offset[p, 1], offset[p, 2]
        clearance_sq = (lx * lx + lz * lz) + ly * ly - radius[p] * radius[p]
        for k in range(k_count):
            wx, wy, wz = rel[p, 0] + a_dt[k, 0], rel[p, 1] + a_dt[k, 1], rel[p, 2] + a_dt[k, 2]
            closing = (wx * lx + wz * lz) + wy * ly
            speed_sq = (wx * wx + wz * wz) + wy * wy
            disc = closing * closing - speed_sq * clearance_sq
            if closing > 0.0 and disc > 0.0:
                t = max((closing - math.sqrt(disc)) / speed_sq, 0.0) * factor[p]
                if t <= horizon_s and t < out[k]:
                    out[k] = t
    return out


@njit(cache=True, nogil=True)
def own_grid(d_sq: NDArray[np.float64], v_sq: NDArray[np.float64], vertical_ok: NDArray[np.bool_],
             v_max_sq: float, v_min_sq: float, check_speed: bool,
             ok: NDArray[np.bool_], cost: NDArray[np.float64]) -> None:
    """The tensor grid's target cost and own limits from per-axis terms (V, 3, n): fills
    ``cost`` and ``ok`` (V, n³), north slowest; sums ``(x + y) + z`` as numpy broadcasts."""
    n = d_sq.shape[2]
    for v in range(d_sq.shape[0]):
        k = 0
        for i in range(n):
            for j in range(n):
                dxy = d_sq[v, 0, i] + d_sq[v, 1, j]
                sxy = v_sq[v, 0, i] + v_sq[v, 1, j]
                for m in range(n):
                    cost[v, k] = math.sqrt(dxy + d_sq[v, 2, m])
                    fine = vertical_ok[v, m]
                    if check_speed:
                        s = sxy + v_sq[v, 2, m]
                        fine = fine and s <= v_max_sq and s >= v_min_sq
                    ok[v, k] = fine
                    k += 1


@njit(cache=True, nogil=True)
def choose_rows(preferred: NDArray[np.bool_], feasible: NDArray[np.bool_],
                cost: NDArray[np.float64], accel_norm: NDArray[np.float64],
                index: NDArray[np.intp], ok: NDArray[np.bool_]) -> None:
    """Per row: the preferred candidate nearest the target if any, else the feasible one; ties
    to the smaller ``|a|``, then the lower index. ``ok`` False when none (or a NaN cost, as
    ``np.argmin`` would return it)."""
    rows, k_count = cost.shape
    for r in range(rows):
        pool = preferred
        has = False
        for k in range(k_count):
            if preferred[r, k]:
                has = True
                break
        if not has:
            pool = feasible
        best, best_k, found, nan = np.inf, 0, False, False
        for k in range(k_count):
            if pool[r, k]:
                c = cost[r, k]
                if c != c:
                    nan, best_k = True, k
                    break
                if c < best or (c == best and found and accel_norm[k] < accel_norm[best_k]):
                    best, best_k, found = c, k, True
        index[r] = best_k
        ok[r] = found and not nan


@njit(cache=True, nogil=True)
def keep_pairs(offset: NDArray[np.float64], rel: NDArray[np.float64], radius: NDArray[np.float64],
               cooperative: NDArray[np.bool_], reach_mps: float, wrong_side_radii: float,
               vehicle_horizon_s: float, horizon_s: float, prune: bool) -> NDArray[np.bool_]:
    """Which pairs count: the rule of ``vehicle_horizon_s`` (cooperative pairs only: not
    pruning, see :class:`companion.avoidance.AvoidanceParams`) and, with ``prune``, the
    lossless pruning; ``inf`` for a horizon means none.

    Lossless pruning: False for a pair no candidate's velocity can bring into its cone. Every
    candidate's relative velocity lies in the ball of radius ``reach`` (the box's corner times
    Δt) around ``rel``; the ball meets the cone (half-angle β, widened for the side rule of
    cooperative spheres, whose vertical deviation is not counted, so ``rel`` without it) only
    if the angle between ``rel`` and the line of sight is under β plus the ball's angular
    radius: cos φ > cos(β + δ), times |l||c|, with sin β = r/|l|, sin δ = reach/|c|. Inside the
    sphere, or with the apex inside the ball, the pair is kept. With ``horizon_s``, a sphere no
    candidate reaches within it is dropped too: the earliest contact is at least gap / (|rel| +
    reach), half that for a cooperative pair (whose relative velocity is twice ``rel``).
    """
    out = np.zeros(offset.shape[0], dtype=np.bool_)
    reach = reach_mps * (1.0 + 1e-9) + 1e-12
    for p in range(offset.shape[0]):
        lx, ly, lz = offset[p, 0], offset[p, 1], offset[p, 2]
        cx, cy, cz = rel[p, 0], rel[p, 1], rel[p, 2]
        l_sq = lx * lx + ly * ly + lz * lz
        coop = cooperative[p]
        speed = math.sqrt(cx * cx + cy * cy + cz * cz) + reach_mps
        earliest = (math.sqrt(l_sq) - radius[p]) / (2.0 * speed if coop else speed) - 1e-9
        if coop and not earliest <= vehicle_horizon_s:
            continue
        if not prune:
            out[p] = True
            continue
        if not earliest <= horizon_s:
            continue
        r = wrong_side_radii * radius[p] if coop else radius[p]
        if coop and lx * lx + ly * ly > 0.01 * l_sq:  # sided: no credit for vertical deviation
            # up = (l x up_ned) x l, normalised; rel loses its component along it.
            rx, ry = -ly, lx  # l x (0, 0, -1)
            ux, uy, uz = ry * lz, -rx * lz, rx * ly - ry * lx
            norm = max(math.sqrt(ux * ux + uy * uy + uz * uz), 1e-300)
            ux, uy, uz = ux / norm, uy / norm, uz / norm
            along = cx * ux + cy * uy + cz * uz
            cx, cy, cz = cx - along * ux, cy - along * uy, cz - along * uz
        c_sq = cx * cx + cy * cy + cz * cz
        r_sq = r * r
        bound = (math.sqrt(max(l_sq - r_sq, 0.0) * max(c_sq - reach * reach, 0.0)) - r * reach)
        out[p] = (l_sq <= r_sq or c_sq <= reach * reach
                  or cx * lx + cy * ly + cz * lz > bound - 1e-9 * (l_sq + c_sq) - 1e-12)
    return out


def warm_up() -> float:
    """Compile (or load from the cache) every kernel on tiny inputs; seconds it took."""
    start = time.perf_counter()
    three = np.zeros((1, 3))
    one = np.ones(1)
    cone_flags(np.zeros(1, np.intp), np.zeros(1, np.int8), np.zeros((3, 5), np.float32),
               np.ones(1, np.float32), np.zeros((5, 2), np.float32), np.zeros((1, 2), bool),
               np.zeros((1, 2), bool))
    min_time_to_collision(three, three, one, one, np.zeros((2, 3)), math.inf)
    own_grid(np.zeros((1, 3, 2)), np.zeros((1, 3, 2)), np.ones((1, 2), bool), 1.0, 0.0, True,
             np.zeros((1, 8), bool), np.zeros((1, 8)))
    choose_rows(np.zeros((1, 2), bool), np.ones((1, 2), bool), np.zeros((1, 2)), np.zeros(2),
                np.zeros(1, np.intp), np.zeros(1, bool))
    keep_pairs(three, three, one, np.zeros(1, bool), 1.0, 2.0, math.inf, math.inf, True)
    return time.perf_counter() - start
