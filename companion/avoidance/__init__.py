"""The avoidance core: 3-D velocity obstacles and acceleration selection (Wang & Hu).

Pure numpy (and its hot loops compiled, :mod:`companion.kernels`), no I/O, no clocks: arrays
in, :class:`Decision` out. The companion daemon (a formation's step through
:mod:`companion.plans`) and the offline simulator (:mod:`sim.offline`) call this package;
nothing re-implements it. The MAVLink emulator plays PX4, not the companion, and does not call
it. All vectors are local NED (north, east, down) in metres, m/s and m/s².

The public face is this module's ``__all__``, one way in for each job:

- **one vehicle:** ``Planner(params).decide(position, velocity, target, obstacles,
  neighbours)``;
- **a formation's step:** :func:`plan_formation` on a snapshot of every member (every
  member's row evaluated here, or combined from the rows the members shared,
  :func:`member_rows`), then :func:`confirm` on the member's fresh state;
- **a whole fleet in one process** (a simulator): :func:`fleet_step`;
- **the data types:** :class:`AvoidanceParams`, :class:`Fence`, :class:`Spheres`, :class:`FormationState`,
  :class:`MemberRow`, :class:`Decision`, :class:`Part`, ``Strategy``.

The layers live in modules of their own: ``_types`` (the data types), ``_planner`` (the cones,
A_u, the spheres of 7 to 9 and one vehicle's selection: :class:`Planner`), ``_formation``
(formation keeping, 5) and ``_splitting`` (6). Their other names are the pipeline's stages,
for the core's own use and its tests; they may change without notice.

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
   obstacle they pass through, then each group keeps formation as in 5. See
   :func:`~companion.avoidance._splitting.split_part` for the reconstruction of the missing
   Table 1.
7. **Avoidance inside the formation (§2.4).** A neighbour nearer than ``d_th`` is one more
   sphere of radius ``d_safe`` moving with the neighbour's velocity.

8. **Other vehicles (ours).** Vehicles outside one's formation are ``cooperative`` spheres:
   reciprocal cones (apex at the mean of the two velocities) with a side rule, counted from
   when they could be reached within ``vehicle_horizon_s`` (see :meth:`Planner.evaluate`).
9. **Ground and ceiling (ours).** No candidate's stopping path may cross ``min_altitude_m``
   or ``max_altitude_m``.
10. **Geofence (ours).** No candidate's stopping path may leave the fence's inclusion zones
    or enter an exclusion zone, nor come nearer than its margin to their edges
    (:class:`Fence`, ``AvoidanceParams.fence``; docs/geofence.md).

Beyond the paper, each a switch in :class:`AvoidanceParams`: a time horizon on the cone
(``horizon_s``), radius inflation for sensing error and for the age of an observation
(``radius_margin_m``, ``radius_growth_mps``), extrapolation of observations by their age
(:func:`~companion.avoidance._planner.extrapolate`), a braking-aware target point
(``target_point="stopping"``), a pull back to the formation's slots (``shape_gain``) and the
formation's release near its goal (``formation_release_m``).
"""

from __future__ import annotations

from ._fence import Circle, Fence
from ._formation import confirm, fleet_step, member_rows, plan_formation
from ._planner import Planner
from ._types import AvoidanceParams, Decision, FormationState, MemberRow, Part, Spheres, Strategy

__all__ = ["AvoidanceParams", "Circle", "Decision", "Fence", "FormationState", "MemberRow", "Part", "Planner",
           "Spheres", "Strategy", "confirm", "fleet_step", "member_rows", "plan_formation"]
