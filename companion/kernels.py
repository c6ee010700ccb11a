"""The avoidance core's hot loops, compiled with numba: pure functions, arrays in and out.

Why compiled: numpy evaluates a cone on all K candidates as whole (P, K) temporaries and pays
~1-5 µs per call on small arrays, of which one decision made ~150; with numpy alone a decision
stayed at ~2x (20 spheres) and ~5x (100) its target, a 1000-vehicle swap step at 12x ORCA's
(README, "Cost of a decision"). Here each loop is one pass: the visibility mask of a scene,
the pairs that count (with the lossless pruning), every candidate's limits and target cost,
the cones over the candidate grid, the choice, times to collision and the least-bad order.
:mod:`companion.avoidance` keeps the algorithm and its public API, and its planner
(:class:`companion.avoidance.Planner`) calls these.

The same bits as numpy gave (benchmarks/check_same_choice.py compares every choice):

- the float32 cone products are fused multiply-adds over the basis ``[a·Δt, 1, |a·Δt|²]`` in
  that order, which is what OpenBLAS's sgemm computes for ``coeff @ basis``; the Gram form of
  a squared distance uses dgemm's FMAs likewise. Written down here, the order no longer
  depends on the machine's BLAS;
- float64 sums over three axes keep numpy's order: ``(x + z) + y`` where numpy used einsum,
  ``(x + y) + z`` where it broadcast; nothing is contracted into an FMA but those (numba does
  not without fastmath).

No I/O, no state. :func:`warm_up` compiles (or loads from numba's cache, ``cache=True``) every
kernel on tiny inputs, so that no decision waits for compilation. NaN compares false here as in
numpy; the input checks where values enter (companion/link.py, the bus schema, scenario files)
are what keeps NaN and inf out, and a non-finite own state is never a feasible decision.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit, types
from numba.core.registry import CPUDispatcher as Dispatcher
from numba.extending import intrinsic
from numpy.typing import NDArray

__all__ = ["choose_rows", "cone_coefficients", "cone_feasible", "cone_flags", "gather_pairs",
           "least_bad", "least_bad_rows", "min_time_to_collision", "nearest_feasible", "own_grid", "vertical_violation",
           "visibility", "warm_up", "compiled"]

_KIND_PLAIN, _KIND_SIDED = 0, 1
#: numpy's float semantics (x/0 is inf or NaN, no exception), cached on disk.
_kernel = njit(cache=True, nogil=True, error_model="numpy")
_inline = njit(cache=True, inline="always", error_model="numpy")
_warm_s: float | None = None


def _fma_of(kind):  # type: ignore[no-untyped-def]
    @intrinsic
    def fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]
        """a·b + c rounded once: LLVM's fma, exact on every target."""
        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            return builder.fma(*args)
        return kind(kind, kind, kind), codegen
    return fma


#: What OpenBLAS's sgemm and dgemm compute per product term (checked bit for bit).
_fma32, _fma64 = _fma_of(types.float32), _fma_of(types.float64)


@_inline
def _form(c: NDArray[np.float32], b: tuple, k: int) -> float:  # type: ignore[type-arg]
    """The linear form ``c`` (5,) on basis column ``k``: FMAs in the basis' order."""
    r = c[0] * b[0][k]
    r = _fma32(c[1], b[1][k], r)
    r = _fma32(c[2], b[2][k], r)
    r = _fma32(c[3], b[3][k], r)
    return _fma32(c[4], b[4][k], r)


@_kernel
def cone_flags(vehicle: NDArray[np.intp], kind: NDArray[np.int8], coeff: NDArray[np.float32],
               widen: NDArray[np.float32], basis: NDArray[np.float32], blocked: NDArray[np.bool_],
               wrong: NDArray[np.bool_]) -> None:
    """OR each pair's cone into its vehicle's rows of ``blocked`` and ``wrong`` (V, K).

    ``coeff`` (3P, 5): pair p's rows 3p, 3p+1, 3p+2. A plain pair (kind 0): closing ``w·l`` and
    ``|w|²·max(|l|² - r², 0)``; inside when ``(w·l)|w·l|`` exceeds the second. A sided pair
    (kind 1, :func:`cone_coefficients`): ``w_l·tan β``, ``w_right``,
    credited ``w_up``; inside when ``(w_l tan β)|w_l tan β| > w_right² + max(w_up, 0)²``, on
    the wrong side when also ``w_right <= 0`` and that holds with the cone widened by
    ``widen[p]``. The candidate loops have no branch, so they run on SIMD lanes.
    """
    b = (basis[0], basis[1], basis[2], basis[3], basis[4])
    zero = np.float32(0.0)
    for p in range(len(vehicle)):
        out = blocked[vehicle[p]]
        c0, c1, c2 = coeff[3 * p].copy(), coeff[3 * p + 1].copy(), coeff[3 * p + 2].copy()
        if kind[p] == _KIND_PLAIN:
            for k in range(len(out)):
                closing = _form(c0, b, k)
                out[k] |= abs(closing) * closing > _form(c1, b, k)
        else:
            side, w = wrong[vehicle[p]], widen[p]
            for k in range(len(out)):
                along = _form(c0, b, k)
                w_right = _form(c1, b, k)
                w_up = max(_form(c2, b, k), zero)
                signed = abs(along) * along
                perp = w_right * w_right + w_up * w_up
                out[k] |= signed > perp
                side[k] |= (w_right <= zero) & (signed * w > perp)


@_kernel
def cone_feasible(starts: NDArray[np.intp], kind: NDArray[np.int8], coeff: NDArray[np.float32],
                  widen: NDArray[np.float32], basis: NDArray[np.float32],
                  feasible: NDArray[np.bool_], preferred: NDArray[np.bool_]) -> None:
    """:func:`cone_flags` applied to the candidates (V, K): ``feasible`` cleared where a
    candidate is inside some cone, ``preferred`` where it is inside one or on the wrong side of
    a sided one (``preferred`` implies ``feasible`` on entry). Row v's pairs are
    ``starts[v]:starts[v + 1]`` (their coefficients as for :func:`cone_flags`).

    The same bits as ``feasible &= ~blocked; preferred &= ~blocked & ~wrong``, with less work:
    a candidate that is already infeasible (its limits, or a cone before) stays so whatever the
    other cones say, and then whether it is preferred does not matter either. So once enough
    of the candidates a row still tests are out, the rest are packed (their basis columns
    copied, contiguous, for SIMD) and only they meet the next cones; a row stops when none is
    left. At a 1000-vehicle swap's centre (119 pairs a row) that leaves about a tenth
    of :func:`cone_flags`' candidate tests.
    """
    k_count = basis.shape[1]
    full = (basis[0], basis[1], basis[2], basis[3], basis[4])
    packed = (np.empty(k_count, np.float32), np.empty(k_count, np.float32),
              np.empty(k_count, np.float32), np.empty(k_count, np.float32),
              np.empty(k_count, np.float32))
    index = np.empty(k_count, dtype=np.intp)
    side = np.empty(k_count, dtype=np.bool_)
    out = np.empty(k_count, dtype=np.bool_)
    for v in range(starts.shape[0] - 1):
        lo, hi = starts[v], starts[v + 1]
        if hi == lo:
            continue
        b, n, is_packed, dead = full, k_count, False, 0
        for k in range(k_count):
            out[k] = not feasible[v, k]
            side[k] = False
            dead += out[k]
        for p in range(lo, hi):
            if dead == n:
                break
            c0, c1, c2 = coeff[3 * p].copy(), coeff[3 * p + 1].copy(), coeff[3 * p + 2].copy()
            if kind[p] == _KIND_PLAIN:
                dead = _plain_pass(c0, c1, b[0], b[1], b[2], b[3], b[4], out, n)
            else:
                dead = _sided_pass(c0, c1, c2, widen[p], b[0], b[1], b[2], b[3], b[4], out,
                                   side, n)
            # Pack the candidates still feasible when the pairs left would test enough of the
            # others to repay the copy (a copy costs about eight tests of a candidate).
            if dead < n and (hi - 1 - p) * dead >= 8 * n:
                m = 0
                for j in range(n):
                    if not out[j]:
                        index[m] = index[j] if is_packed else j
                        for row in range(5):
                            packed[row][m] = b[row][j]
                        side[m] = side[j]
                        out[m] = False
                        m += 1
                b, n, is_packed, dead = packed, m, True, 0
        if not is_packed:
            for k in range(k_count):  # & and not, no branch: SIMD
                ok = feasible[v, k] & (not out[k])
                preferred[v, k] = preferred[v, k] & ok & (not side[k])
                feasible[v, k] = ok
            continue
        for j in range(n):  # out[j] False: feasible; True: inside a cone met since packing
            side[j] = preferred[v, index[j]] & (not out[j]) & (not side[j])
            out[j] = not out[j]
        feasible[v, :] = False
        preferred[v, :] = False
        for j in range(n):
            feasible[v, index[j]] = out[j]
            preferred[v, index[j]] = side[j]


@njit(cache=True, nogil=True, error_model="numpy", inline="never")
def _plain_pass(c0: NDArray[np.float32], c1: NDArray[np.float32], b0: NDArray[np.float32],
                b1: NDArray[np.float32], b2: NDArray[np.float32], b3: NDArray[np.float32],
                b4: NDArray[np.float32], out: NDArray[np.bool_], n: int) -> int:
    """One plain cone on candidates ``0:n`` of the basis columns ``b0..b4``: ``out`` |= inside;
    returns how many are out. A function of its own, so that its loop compiles to SIMD
    whichever arrays it is given (checked in its assembly: ymm FMAs)."""
    b = (b0, b1, b2, b3, b4)
    for j in range(n):
        closing = _form(c0, b, j)
        out[j] |= abs(closing) * closing > _form(c1, b, j)
    return _count(out, n)


@njit(cache=True, nogil=True, error_model="numpy", inline="never")
def _sided_pass(c0: NDArray[np.float32], c1: NDArray[np.float32], c2: NDArray[np.float32],
                w: float, b0: NDArray[np.float32], b1: NDArray[np.float32],
                b2: NDArray[np.float32], b3: NDArray[np.float32], b4: NDArray[np.float32],
                out: NDArray[np.bool_], side: NDArray[np.bool_], n: int) -> int:
    """:func:`_plain_pass` for a sided cone, with ``side`` |= on the wrong side."""
    b = (b0, b1, b2, b3, b4)
    zero = np.float32(0.0)
    for j in range(n):
        along = _form(c0, b, j)
        w_right = _form(c1, b, j)
        w_up = max(_form(c2, b, j), zero)
        signed = abs(along) * along
        perp = w_right * w_right + w_up * w_up
        out[j] |= signed > perp
        side[j] |= (w_right <= zero) & (signed * w > perp)
    return _count(out, n)


@_inline
def _count(flags: NDArray[np.bool_], n: int) -> int:
    """How many of ``flags[:n]`` are set (a loop of its own: counting in the cone loop would
    keep that loop off SIMD)."""
    total = 0
    for j in range(n):
        total += flags[j]
    return total


@_kernel
def cone_coefficients(offset: NDArray[np.float64], rel: NDArray[np.float64],
                      radius: NDArray[np.float64], cooperative: NDArray[np.bool_],
                      wrong_side_radii: float) -> tuple[NDArray[np.float32], NDArray[np.int8],
                                                        NDArray[np.float32]]:
    """Each pair's cone as three float32 linear forms ``(d, rel·d, e)`` on the basis
    ``[a·Δt, 1, |a·Δt|²]``, for :func:`cone_flags`: coefficients (3P, 5), kind (P,: 0 plain,
    1 sided) and the sided pairs' widening (P,). float32: these only decide on which side of a
    cone's surface a candidate lies, which a 1e-7 relative error moves by micrometres (the
    radius margin is a metre).

    Plain (Eq. 2.6): ``(w·l)|w·l| > |w|²·max(|l|² - r², 0)``, which also holds inside the
    sphere (any closing velocity): forms ``w·l`` and ``|w|²·max(|l|² - r², 0)``. Inside the
    sphere only the sign of ``w·l`` counts, so there ``l`` is scaled by a power of two to the
    order of 1: the same float32 bits times that power where float32 holds ``l``, the right
    sign where it does not (1e-110 m from a centre, ``l`` would round to zero and every
    velocity would look receding).

    Sided (cooperative, line of sight more than ~6 degrees from vertical, farther than
    ``wrong_side_radii`` radii): the reciprocal cone and side rule. Turning by the same yaw,
    two vehicles in a mirrored encounter swerve to opposite sides and their reciprocal halves
    add up; climbing, both climb and their halves cancel. So a vertical deviation is credited
    only away from the other vehicle (up when it is lower, down when it is higher, not at all
    within ~6 degrees of level) and only a horizontal one to the right counts as *preferred*
    (the right-hand rule). In the basis (l̂, right, up) of the line of sight the cone is
    ``w_l·tan β > |(w_right, max(w_away, 0))|``: forms ``w_l·tan β``, ``w_right``, ``w_away``;
    the wrong side is ``w_right <= 0`` inside the cone widened to ``wrong_side_radii`` radii
    (tan² β times the widening).
    """
    n = offset.shape[0]
    coeff = np.zeros((3 * n, 5))
    kind = np.zeros(n, dtype=np.int8)
    widen = np.ones(n)
    for p in range(n):
        lx, ly, lz = offset[p, 0], offset[p, 1], offset[p, 2]
        cx, cy, cz = rel[p, 0], rel[p, 1], rel[p, 2]
        r = radius[p]
        l_sq = (lx * lx + lz * lz) + ly * ly  # numpy's einsum order
        clear_sq = max(l_sq - r * r, 0.0)
        wide = wrong_side_radii * r
        if cooperative[p] and lx * lx + ly * ly > 0.01 * l_sq and l_sq > wide * wide:
            kind[p] = _KIND_SIDED
            length = math.sqrt(l_sq)
            rx, ry = -ly, lx  # l x (0, 0, -1): right of the line of sight
            norm = math.sqrt(rx * rx + ry * ry)
            rx, ry = rx / norm, ry / norm
            ux, uy, uz = ry * lz / length, -rx * lz / length, (rx * ly - ry * lx) / length
            away = 0.0 if abs(lz) <= 0.1 * length else (1.0 if lz > 0.0 else -1.0)
            scale = (r / math.sqrt(clear_sq)) / length  # tan β / |l|
            _set_form(coeff, 3 * p, lx * scale, ly * scale, lz * scale, cx, cy, cz)
            _set_form(coeff, 3 * p + 1, rx, ry, 0.0, cx, cy, cz)
            _set_form(coeff, 3 * p + 2, ux * away, uy * away, uz * away, cx, cy, cz)
            widen[p] = (wrong_side_radii * wrong_side_radii) * clear_sq / (l_sq - wide * wide)
        else:
            if clear_sq == 0.0:
                biggest = max(abs(lx), abs(ly), abs(lz))
                if biggest > 0.0:
                    e = math.frexp(biggest)[1]
                    lx, ly, lz = math.ldexp(lx, -e), math.ldexp(ly, -e), math.ldexp(lz, -e)
            _set_form(coeff, 3 * p, lx, ly, lz, cx, cy, cz)
            q = 3 * p + 1
            twice = 2.0 * clear_sq
            coeff[q, 0], coeff[q, 1], coeff[q, 2] = twice * cx, twice * cy, twice * cz
            coeff[q, 3] = clear_sq * (cx * cx + cy * cy + cz * cz)
            coeff[q, 4] = clear_sq
    return coeff.astype(np.float32), kind, widen.astype(np.float32)


@_inline
def _set_form(coeff: NDArray[np.float64], row: int, dx: float, dy: float, dz: float, cx: float,
              cy: float, cz: float) -> None:
    """The form ``(rel + a·Δt)·d``: coefficients ``(d, rel·d, 0)``."""
    coeff[row, 0], coeff[row, 1], coeff[row, 2] = dx, dy, dz
    coeff[row, 3] = cx * dx + cy * dy + cz * dz


@_kernel
def min_time_to_collision(offset: NDArray[np.float64], rel: NDArray[np.float64],
                          radius: NDArray[np.float64], factor: NDArray[np.float64],
                          a_dt: NDArray[np.float64], horizon_s: float) -> NDArray[np.float64]:
    """Smallest time to collision over the pairs, per candidate ``rel + a_dt[k]``: (K,).

    :func:`companion.avoidance._planner.time_to_collision` per pair, times ``factor`` (0.5 for a
    cooperative pair), inf beyond ``horizon_s`` (inf: no horizon). See :func:`_min_ttc_into`.
    """
    out = np.full(a_dt.shape[0], np.inf)
    ax, ay, az = a_dt[:, 0].copy(), a_dt[:, 1].copy(), a_dt[:, 2].copy()
    _min_ttc_into(out, offset, rel, radius, factor, 0, offset.shape[0], ax, ay, az,
                  _largest_norm(ax, ay, az), horizon_s)
    return out


@_inline
def _largest_norm(ax: NDArray[np.float64], ay: NDArray[np.float64],
                  az: NDArray[np.float64]) -> float:
    """The largest |a_dt[k]|: the radius of the ball every candidate's velocity change is in."""
    biggest = 0.0
    for k in range(ax.shape[0]):
        biggest = max(biggest, math.sqrt(ax[k] * ax[k] + ay[k] * ay[k] + az[k] * az[k]))
    return biggest


@_inline
def _min_ttc_into(out: NDArray[np.float64], offset: NDArray[np.float64],
                  rel: NDArray[np.float64], radius: NDArray[np.float64],
                  factor: NDArray[np.float64], lo: int, hi: int, ax: NDArray[np.float64],
                  ay: NDArray[np.float64], az: NDArray[np.float64], reach: float,
                  horizon_s: float) -> None:
    """``out[k] = min(out[k], t_p(k))`` over the pairs ``lo:hi``; ``reach`` bounds every
    ``|a_dt[k]|``. Sums as ``(x + z) + y``, numpy's order over three axes; branch free in the
    candidate loop (SIMD).

    A pair whose plain cone (radius r about the line of sight, the cone of ``rel``) no candidate
    reaches is skipped: every one of its times is inf, which changes no minimum. The test is
    :func:`_reachable`'s, whose slack (1e-9 relative) is far wider than the rounding of the
    hit test here (closing > 0 and a positive discriminant); in a crowd most pairs hit none of
    the candidates (0.6 % of pair-candidates at a 1000-vehicle swap's centre).
    """
    for p in range(lo, hi):
        lx, ly, lz = offset[p, 0], offset[p, 1], offset[p, 2]
        cx, cy, cz = rel[p, 0], rel[p, 1], rel[p, 2]
        l_sq = (lx * lx + lz * lz) + ly * ly
        if not _reachable(lx, ly, lz, cx, cy, cz, l_sq, radius[p], False, reach, 1.0):
            continue
        clearance_sq = l_sq - radius[p] * radius[p]
        f = factor[p]
        for k in range(out.shape[0]):
            wx, wy, wz = cx + ax[k], cy + ay[k], cz + az[k]
            closing = (wx * lx + wz * lz) + wy * ly
            speed_sq = (wx * wx + wz * wz) + wy * wy
            disc = closing * closing - speed_sq * clearance_sq
            hit = (closing > 0.0) & (disc > 0.0)
            t = max((closing - math.sqrt(disc if hit else 0.0)) / speed_sq, 0.0) * f
            t = t if hit & (t <= horizon_s) else np.inf
            out[k] = min(out[k], t)


@_inline
def _violation(pz: float, vz0: float, vz: float, dt: float, brake: float, floor_d: float,
               ceiling_d: float) -> float:
    """Metres by which a stopping path goes below the floor or above the ceiling, beyond where
    the vehicle already is (d of the floor, ceiling: +inf, -inf for none)."""
    dz = pz + 0.5 * (vz0 + vz) * dt
    bad = max(dz + max(vz, 0.0) ** 2 / (2.0 * brake) - max(floor_d, pz), 0.0)
    return bad + max(min(ceiling_d, pz) - (dz - min(vz, 0.0) ** 2 / (2.0 * brake)), 0.0)


@_kernel
def vertical_violation(pos_d: NDArray[np.float64], vel_d: NDArray[np.float64],
                       vz: NDArray[np.float64], dt: float, brake: float, floor_d: float,
                       ceiling_d: float) -> NDArray[np.float64]:
    """:meth:`companion.avoidance.Planner._vertical_violation` for next vertical speeds
    ``vz`` (V, m) of vehicles at ``pos_d``, ``vel_d`` (V,)."""
    out = np.empty(vz.shape)
    for v in range(vz.shape[0]):
        for m in range(vz.shape[1]):
            out[v, m] = _violation(pos_d[v], vel_d[v], vz[v, m], dt, brake, floor_d, ceiling_d)
    return out


@_kernel
def own_grid(pos: NDArray[np.float64], vel: NDArray[np.float64], tgt: NDArray[np.float64],
             ax_dt: NDArray[np.float64], half_inv_brake: NDArray[np.float64], dt: float,
             stopping: bool, v_max: float, v_min: float, reach: float, brake_d: float,
             floor_d: float, ceiling_d: float, ok: NDArray[np.bool_],
             cost: NDArray[np.float64]) -> None:
    """:meth:`companion.avoidance.Planner.limits_and_cost` on the tensor grid (north slowest): fills
    ``cost`` and ``ok`` (V, n³) from per-axis terms, with numpy's order of operations (the
    costs' bits decide ties)."""
    n = ax_dt.shape[1]
    d_sq, v_sq = np.empty((3, n)), np.empty((3, n))
    vertical_ok = np.empty(n, dtype=np.bool_)
    half = 0.5 * dt
    for v in range(pos.shape[0]):
        for a in range(3):
            base = (pos[v, a] - tgt[v, a]) + half * vel[v, a]
            for i in range(n):
                vn = vel[v, a] + ax_dt[a, i]
                d = base + half * vn
                if stopping:  # braking per axis, as the box is
                    d += vn * abs(vn) * half_inv_brake[a]
                d_sq[a, i], v_sq[a, i] = d * d, vn * vn
        speed = math.sqrt(vel[v, 0] ** 2 + vel[v, 1] ** 2 + vel[v, 2] ** 2)
        # Skipped (exactly) when no candidate can reach a limit: |v'| is within |v| ± reach,
        # and the vertical speed within ±reach, which bounds the braking distance.
        check_speed = speed + reach >= v_max or (v_min > 1e-9 and speed - reach <= v_min)
        v_max_sq = (v_max + 1e-9) ** 2
        v_min_sq = (v_min - 1e-9) ** 2 if v_min > 1e-9 else -np.inf
        fastest = abs(vel[v, 2]) + reach
        bound = fastest * dt + fastest * fastest / (2.0 * brake_d)
        near = pos[v, 2] + bound >= floor_d or pos[v, 2] - bound <= ceiling_d
        for m in range(n):
            vertical_ok[m] = not near or _violation(pos[v, 2], vel[v, 2], vel[v, 2] + ax_dt[2, m],
                                                    dt, brake_d, floor_d, ceiling_d) == 0.0
        dz, sz = d_sq[2], v_sq[2]
        unlimited = not check_speed
        for i in range(n):
            for j in range(n):
                dxy, sxy = d_sq[0, i] + d_sq[1, j], v_sq[0, i] + v_sq[1, j]
                row_cost, row_ok = cost[v, (i * n + j) * n:], ok[v, (i * n + j) * n:]
                for m in range(n):  # branch free: SIMD
                    row_cost[m] = math.sqrt(dxy + dz[m])
                    s = sxy + sz[m]
                    row_ok[m] = vertical_ok[m] & (((s <= v_max_sq) & (s >= v_min_sq)) | unlimited)


@_inline
def _before(a: float, b: float) -> bool:
    """a sorts before b, NaN last (as numpy sorts)."""
    return a < b or (a == a and b != b)


@_kernel
def least_bad(vel: NDArray[np.float64], a_dt: NDArray[np.float64], samples: int, v_max: float,
              v_min: float, vertical: NDArray[np.float64], ttc: NDArray[np.float64],
              cost: NDArray[np.float64]) -> int:
    """:meth:`companion.avoidance.Planner.least_bad`: the first candidate in the order of the
    least altitude violation (``vertical`` per vertical sample, the zero of an even grid
    last), the latest collision (capped at 1e9 s), the least speed-limit excess, the target
    cost, the index."""
    return _least_bad_of(vel, a_dt, samples, v_max, v_min, vertical, ttc, cost)


@_kernel
def least_bad_rows(rows: NDArray[np.intp], starts: NDArray[np.intp],
                   offset: NDArray[np.float64], rel: NDArray[np.float64],
                   radius: NDArray[np.float64], factor: NDArray[np.float64],
                   vel: NDArray[np.float64], a_dt: NDArray[np.float64], samples: int,
                   v_max: float, v_min: float, vertical: NDArray[np.float64], horizon_s: float,
                   cost: NDArray[np.float64]) -> NDArray[np.intp]:
    """:func:`least_bad` of each row in ``rows`` at once: row ``rows[i]``'s pairs are
    ``starts[row]:starts[row + 1]``, its vertical violations ``vertical[i]``; times to
    collision as :meth:`companion.avoidance.Planner.time_to_collision` gives them (the pairs'
    smallest, inf beyond ``horizon_s``; inf: none). One call for every row without a feasible
    candidate (a crowd's centre has hundreds), not one per row."""
    out = np.empty(rows.shape[0], dtype=np.intp)
    ax, ay, az = a_dt[:, 0].copy(), a_dt[:, 1].copy(), a_dt[:, 2].copy()
    reach = _largest_norm(ax, ay, az)
    ttc = np.empty(a_dt.shape[0])
    for i in range(rows.shape[0]):
        row = rows[i]
        ttc[:] = np.inf
        _min_ttc_into(ttc, offset, rel, radius, factor, starts[row], starts[row + 1], ax, ay, az,
                      reach, np.inf)
        for k in range(ttc.shape[0]):
            if ttc[k] > horizon_s:
                ttc[k] = np.inf
        out[i] = _least_bad_of(vel[row], a_dt, samples, v_max, v_min, vertical[i], ttc,
                               cost[row])
    return out


@_inline
def _least_bad_of(vel: NDArray[np.float64], a_dt: NDArray[np.float64], samples: int,
                  v_max: float, v_min: float, vertical: NDArray[np.float64],
                  ttc: NDArray[np.float64], cost: NDArray[np.float64]) -> int:
    """:func:`least_bad`'s order, for one row."""
    tensor = samples ** 3
    best = 0
    best_key = (np.inf, np.inf, np.inf, np.inf)
    for k in range(a_dt.shape[0]):
        x, y, z = vel[0] + a_dt[k, 0], vel[1] + a_dt[k, 1], vel[2] + a_dt[k, 2]
        speed = math.sqrt((x * x + y * y) + z * z)
        excess = max(speed - v_max, 0.0) + max(v_min - speed, 0.0)
        key = (vertical[k % samples] if k < tensor else vertical[samples], -min(ttc[k], 1e9),
               excess, cost[k])
        if k == 0 or _key_before(key, best_key):
            best, best_key = k, key
    return best


@_inline
def _key_before(a: tuple, b: tuple) -> bool:  # type: ignore[type-arg]
    for i in range(4):
        if _before(a[i], b[i]):
            return True
        if _before(b[i], a[i]):
            return False
    return False


@_kernel
def choose_rows(preferred: NDArray[np.bool_], feasible: NDArray[np.bool_],
                cost: NDArray[np.float64], accel_norm: NDArray[np.float64],
                index: NDArray[np.intp], ok: NDArray[np.bool_]) -> None:
    """Per row: the preferred candidate nearest the target if any, else the feasible one; ties
    to the smaller ``|a|``, then the lower index. ``ok`` False when none has a finite cost
    (or some has a NaN one, as ``np.argmin`` would pick it)."""
    rows, k_count = cost.shape
    bits = cost.view(np.int64)  # a cost is >= +0 (a norm): its bits order as the values do
    inf_bits = np.array([np.inf]).view(np.int64)[0]
    for r in range(rows):
        pool = preferred[r] if preferred[r].any() else feasible[r]
        c, b = cost[r], bits[r]
        best_bits, nan = inf_bits, False
        for k in range(k_count):  # integer min: SIMD lanes, no chain of float compares
            nan |= pool[k] & (c[k] != c[k])
            best_bits = min(best_bits, b[k] if pool[k] else inf_bits)
        best = np.inf if nan else np.array([best_bits]).view(np.float64)[0]
        chosen, found = 0, False
        for k in range(k_count):
            if c[k] == best and pool[k] and (not found or accel_norm[k] < accel_norm[chosen]):
                chosen, found = k, True
        index[r] = chosen
        ok[r] = best < np.inf and not nan


@_kernel
def nearest_feasible(feasible: NDArray[np.bool_], accels: NDArray[np.float64],
                     wanted: NDArray[np.float64], cost: NDArray[np.float64]) -> int:
    """The feasible candidate nearest ``wanted``, ties to the least cost (NaN last), then the
    lower index: ``np.lexsort((arange, cost, where(feasible, |accels - wanted|, inf)))[0]``
    with the distance as ``np.linalg.norm(..., axis=1)`` rounds it (``sqrt((x² + y²) + z²)``).
    -1 when no feasible candidate has a distance (none feasible, or ``wanted`` not finite)."""
    best, best_d, best_c = -1, np.inf, np.inf
    for k in range(accels.shape[0]):
        if not feasible[k]:
            continue
        x, y, z = accels[k, 0] - wanted[0], accels[k, 1] - wanted[1], accels[k, 2] - wanted[2]
        d = math.sqrt((x * x + y * y) + z * z)
        c = cost[k] if cost[k] == cost[k] else np.inf
        if d == d and (best < 0 or d < best_d or (d == best_d and c < best_c)):
            best, best_d, best_c = k, d, c
    return best


@_kernel
def gather_pairs(visible: NDArray[np.bool_], pos: NDArray[np.float64], vel: NDArray[np.float64],
                 centre: NDArray[np.float64], sphere_vel: NDArray[np.float64],
                 radius: NDArray[np.float64], cooperative: NDArray[np.bool_], reach_mps: float,
                 wrong_side_radii: float, vehicle_horizon_s: float, horizon_s: float,
                 prune: bool) -> tuple[NDArray[np.intp], NDArray[np.float64],
                                       NDArray[np.float64], NDArray[np.float64],
                                       NDArray[np.bool_]]:
    """The (vehicle, sphere) pairs of the mask ``visible`` (V, S) that count, by vehicle:
    vehicle, offset (centre - position), rel (velocity - the cone's apex: the sphere's
    velocity, or the mean of both for a cooperative one), radius, cooperative.

    A cooperative pair counts only when some candidate could reach it within
    ``vehicle_horizon_s`` (not pruning, see :class:`companion.avoidance.AvoidanceParams`); with
    ``prune``, :func:`_reachable` drops what no candidate can be constrained by. ``inf`` for a
    horizon means none.
    """
    count = 0
    for v in range(visible.shape[0]):
        for s in range(visible.shape[1]):
            count += visible[v, s]
    vehicle, offset = np.empty(count, dtype=np.intp), np.empty((count, 3))
    rel, rad, coop = np.empty((count, 3)), np.empty(count), np.empty(count, dtype=np.bool_)
    kept = 0
    for v in range(visible.shape[0]):
        for s in range(visible.shape[1]):
            if not visible[v, s]:
                continue
            c = cooperative[s]
            half = 0.5 if c else 1.0  # v - (v + v_o)/2 = (v - v_o)/2, exactly
            lx, ly = centre[s, 0] - pos[v, 0], centre[s, 1] - pos[v, 1]
            lz = centre[s, 2] - pos[v, 2]
            cx, cy = (vel[v, 0] - sphere_vel[s, 0]) * half, (vel[v, 1] - sphere_vel[s, 1]) * half
            cz = (vel[v, 2] - sphere_vel[s, 2]) * half
            l_sq = (lx * lx + lz * lz) + ly * ly  # numpy's einsum order
            speed = math.sqrt((cx * cx + cz * cz) + cy * cy) + reach_mps
            earliest = (math.sqrt(l_sq) - radius[s]) / (2.0 * speed if c else speed) - 1e-9
            if c and not earliest <= vehicle_horizon_s:
                continue
            if prune and not (earliest <= horizon_s and _reachable(
                    lx, ly, lz, cx, cy, cz, l_sq, radius[s], c, reach_mps, wrong_side_radii)):
                continue
            vehicle[kept], rad[kept], coop[kept] = v, radius[s], c
            offset[kept, 0], offset[kept, 1], offset[kept, 2] = lx, ly, lz
            rel[kept, 0], rel[kept, 1], rel[kept, 2] = cx, cy, cz
            kept += 1
    return vehicle[:kept], offset[:kept], rel[:kept], rad[:kept], coop[:kept]


@_inline
def _reachable(lx: float, ly: float, lz: float, cx: float, cy: float, cz: float, l_sq: float,
               radius: float, coop: bool, reach_mps: float, wrong_side_radii: float) -> bool:
    """Lossless pruning: False for a pair no candidate's velocity can bring into its cone.

    Every candidate's relative velocity lies in the ball of radius ``reach`` (the box's corner
    times Δt) around ``rel``; the ball meets the cone (half-angle β, widened for the side rule
    of cooperative spheres, whose vertical deviation is not counted, so ``rel`` without it)
    only if the angle between ``rel`` and the line of sight is under β plus the ball's angular
    radius: cos φ > cos(β + δ), times |l||c|, with sin β = r/|l|, sin δ = reach/|c|. Inside
    the sphere, or with the apex inside the ball, the pair is kept. (With ``horizon_s``, a
    sphere no candidate reaches within it is dropped by the caller: the earliest contact is at
    least gap / (|rel| + reach), half that for a cooperative pair, whose relative velocity is
    twice ``rel``.)
    """
    reach = reach_mps * (1.0 + 1e-9) + 1e-12
    r = wrong_side_radii * radius if coop else radius
    if coop and lx * lx + ly * ly > 0.01 * l_sq:  # sided: no credit for vertical deviation
        # up = (l x up_ned) x l, normalised; rel loses its component along it.
        rx, ry = -ly, lx  # l x (0, 0, -1)
        ux, uy, uz = ry * lz, -rx * lz, rx * ly - ry * lx
        norm = max(math.sqrt(ux * ux + uy * uy + uz * uz), 1e-300)
        ux, uy, uz = ux / norm, uy / norm, uz / norm
        along = cx * ux + cy * uy + cz * uz
        cx, cy, cz = cx - along * ux, cy - along * uy, cz - along * uz
    c_sq = (cx * cx + cz * cz) + cy * cy
    r_sq = r * r
    bound = (math.sqrt(max(l_sq - r_sq, 0.0) * max(c_sq - reach * reach, 0.0)) - r * reach)
    return (l_sq <= r_sq or c_sq <= reach * reach
            or (cx * lx + cz * lz) + cy * ly > bound - 1e-9 * (l_sq + c_sq) - 1e-12)


@_inline
def _distance_sq(p: NDArray[np.float64], c: NDArray[np.float64], v: int, s: int,
                 gram: bool) -> float:
    """|c[s] - p[v]|² as numpy computes it: the differences, or for many pairs the Gram form
    |p|² + |c|² - 2 p·c (with dgemm's FMAs), floored at 0."""
    if not gram:
        dx, dy, dz = c[s, 0] - p[v, 0], c[s, 1] - p[v, 1], c[s, 2] - p[v, 2]
        return (dx * dx + dz * dz) + dy * dy
    pp = (p[v, 0] * p[v, 0] + p[v, 2] * p[v, 2]) + p[v, 1] * p[v, 1]
    cc = (c[s, 0] * c[s, 0] + c[s, 2] * c[s, 2]) + c[s, 1] * c[s, 1]
    dot = _fma64(p[v, 2], c[s, 2], _fma64(p[v, 1], c[s, 1], p[v, 0] * c[s, 0]))
    return max((pp + cc) - 2.0 * dot, 0.0)


@_kernel
def neighbour_range_m(d_th_m: float, d_th_lead_s: float, rel_speed_mps: float) -> float:
    """How near a member of one's own formation is seen (§2.4's ``d_th``, grown): within
    ``d_th_m``, or within the distance the pair closes in ``d_th_lead_s`` at their relative
    speed when that is farther.

    Why: a neighbour first seen at ``d_th`` (4 m) at 6.8 m/s leaves 0.6 s, and an airframe
    that lags its setpoints by 0.3-0.4 s (PX4's) cannot turn away in what is left
    (docs/airframe-response.md). The one rule for :meth:`companion.avoidance.Planner.scene`
    (this module's :func:`visibility`) and :meth:`~companion.avoidance.Planner.neighbours_as_obstacles`."""
    return max(d_th_m, rel_speed_mps * d_th_lead_s)


@_kernel
def visibility(pos: NDArray[np.float64], vel: NDArray[np.float64], formation: NDArray[np.intp],
               self_index: NDArray[np.intp], obs_centre: NDArray[np.float64],
               obs_radius: NDArray[np.float64], seen_centre: NDArray[np.float64],
               seen_vel: NDArray[np.float64], seen_radius: NDArray[np.float64],
               seen_formation: NDArray[np.intp], range_m: float, d_th_m: float,
               vehicle_horizon_s: float, reach_mps: float,
               d_th_lead_s: float) -> NDArray[np.bool_]:
    """:meth:`companion.avoidance.Planner.scene`'s mask (V, N + 2W): obstacles in range,
    members of one's own formation nearer than ``d_th_m`` (with ``d_th_lead_s`` > 0: than
    :func:`neighbour_range_m` of their relative speed), vehicles of other formations in
    range and (``vehicle_horizon_s``, inf: none) reachable within it, a little wide.

    Each decider first compares a pair's squared distance with a bound no pair of its can be
    marked beyond (its speed plus the fastest seen one's, for the horizon); the test itself,
    with its square root, runs only within it: the same mask, a third to a half of the time in
    a spread-out crowd."""
    v_count, n, w = pos.shape[0], obs_centre.shape[0], seen_centre.shape[0]
    out = np.zeros((v_count, n + 2 * w), dtype=np.bool_)
    gram_obs, gram_seen = v_count * n > 4096, v_count * w > 4096
    fastest_seen, widest = 0.0, 0.0
    for s in range(w):
        fastest_seen = max(fastest_seen, math.sqrt((seen_vel[s, 0] ** 2 + seen_vel[s, 1] ** 2)
                                                   + seen_vel[s, 2] ** 2))
        widest = max(widest, seen_radius[s])
    if not np.all(np.isfinite(seen_vel)):
        fastest_seen = np.inf  # the bound is then the range, which holds whatever NaN does
    for v in range(v_count):
        for s in range(n):
            sq = _distance_sq(pos, obs_centre, v, s, gram_obs)
            out[v, s] = sq <= (range_m + obs_radius[s]) ** 2
        # No pair of v is marked farther than this (a rel. speed is at most the sum of the two
        # speeds; 1e-6 relative and 1 mm more than the rounding of the speeds and sums can
        # take): beyond it the exact test below is skipped, its answer being False.
        bound_m = range_m
        if vehicle_horizon_s < np.inf:
            own = math.sqrt((vel[v, 0] ** 2 + vel[v, 1] ** 2) + vel[v, 2] ** 2)
            bound_m = min(bound_m, (own + fastest_seen + 2.0 * reach_mps) * vehicle_horizon_s
                          * (1.0 + 1e-6) + 1e-3)
        bound_sq = ((bound_m + widest) * (1.0 + 1e-6) + 1e-3) ** 2
        for s in range(w):
            if s == self_index[v]:
                continue
            sq = _distance_sq(pos, seen_centre, v, s, gram_seen)
            if formation[v] == seen_formation[s]:
                if d_th_lead_s > 0.0:
                    near_m = neighbour_range_m(d_th_m, d_th_lead_s, math.sqrt(
                        _distance_sq(vel, seen_vel, v, s, False)))
                    out[v, n + s] = sq < near_m * near_m
                else:
                    out[v, n + s] = sq < d_th_m ** 2
                continue
            if sq > bound_sq:
                continue
            reach_m = range_m
            if vehicle_horizon_s < np.inf:
                rel_speed = math.sqrt(_distance_sq(vel, seen_vel, v, s, gram_seen))
                reach_m = min(reach_m, (rel_speed + 2.0 * reach_mps) * vehicle_horizon_s
                              * (1.0 + 1e-6) + 1e-3)
            out[v, n + w + s] = sq <= (reach_m + seen_radius[s]) ** 2
    return out


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel on tiny inputs, once per process;
    returns the seconds that first time took (every later call returns the same at once).

    :class:`companion.avoidance.Planner` calls it, so whatever builds a planner (the daemon at
    start, the simulators before their clocks start) has the kernels ready before its first
    decision."""
    global _warm_s
    if _warm_s is not None:
        return _warm_s
    start = time.perf_counter()
    three, one, no = np.zeros((1, 3)), np.ones(1), np.zeros(1, dtype=bool)
    coeff, kind, widen = cone_coefficients(three, three, one, no, 2.0)
    cone_flags(np.zeros(1, np.intp), kind, coeff, widen, np.zeros((5, 2), np.float32),
               np.zeros((1, 2), bool), np.zeros((1, 2), bool))
    min_time_to_collision(three, three, one, one, np.zeros((2, 3)), math.inf)
    own_grid(three, three, three, np.zeros((3, 2)), np.ones(3), 0.1, True, 1.0, 0.0, 1.0, 1.0,
             math.inf, -math.inf, np.zeros((1, 8), bool), np.zeros((1, 8)))
    vertical_violation(one, one, np.zeros((1, 2)), 0.1, 1.0, math.inf, -math.inf)
    least_bad(np.zeros(3), np.zeros((8, 3)), 2, 1.0, 0.0, np.zeros(2), np.zeros(8), np.zeros(8))
    rows = np.zeros(1, np.intp)
    least_bad_rows(rows, np.array([0, 1]), three, three, one, one, three, np.zeros((8, 3)), 2,
                   1.0, 0.0, np.zeros((1, 2)), math.inf, np.zeros((1, 8)))
    cone_feasible(np.array([0, 1]), kind, coeff, widen, np.zeros((5, 2), np.float32),
                  np.ones((1, 2), bool), np.ones((1, 2), bool))
    choose_rows(np.zeros((1, 2), bool), np.ones((1, 2), bool), np.zeros((1, 2)), np.zeros(2),
                np.zeros(1, np.intp), np.zeros(1, bool))
    nearest_feasible(np.ones(2, bool), np.zeros((2, 3)), np.zeros(3), np.zeros(2))
    gather_pairs(np.ones((1, 1), bool), three, three, three, three, one, no, 1.0, 2.0, math.inf,
                 math.inf, True)
    index = np.zeros(1, np.intp)
    visibility(three, three, index, index, three, one, three, three, one, index, 1.0, 1.0, 1.0, 1.0,
               0.0)
    neighbour_range_m(1.0, 0.0, 0.0)
    _warm_s = time.perf_counter() - start
    return _warm_s


def compiled() -> int:
    """How many kernel signatures this process compiled instead of loading them from numba's
    cache (0 after :func:`warm_up` when the cache was found: the image's build checks it, as
    numba keys the cache on each kernel's file path and a second copy of the code is cold)."""
    return sum(sum(f.stats.cache_misses.values()) for f in globals().values()
               if isinstance(f, Dispatcher))
