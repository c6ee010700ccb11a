"""Formation splitting (§2.3, Table 1): the obstacle a formation must part around, and the
part (I-IV) each member passes it through; each part then keeps formation on its own.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ._types import Part, Spheres, Vec

if TYPE_CHECKING:
    from ._planner import Planner

__all__ = ["engaged_obstacle", "split_groups", "split_part"]


def split_groups(planner: Planner, pos: Vec, vel: Vec, own: list[int],
                 obstacles: Spheres) -> tuple[list[list[int]], list[Part]]:
    """The members' groups and parts for a split: one group per part of the engaged obstacle
    (empty groups included), or every member alone when none is engaged. ``pos``, ``vel``: the
    members' extrapolated states; ``own``: each member's own candidate index."""
    m = len(pos)
    parts = [Part.NONE] * m
    engaged = engaged_obstacle(pos, vel, planner.relevant(pos.mean(axis=0), obstacles))
    if engaged is None:
        return [[i] for i in range(m)], parts
    v_next = vel + planner.accels[own] * planner.params.decision_dt_s
    parts = [split_part(pos[i], v_next[i], pos.mean(axis=0), *engaged) for i in range(m)]
    return [[i for i in range(m) if parts[i] == part] for part in Part if part != Part.NONE], parts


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

