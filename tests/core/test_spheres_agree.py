"""The two ways the planner builds what a vehicle avoids give the same candidates.

:meth:`Planner.constraints` builds one vehicle's spheres (one-vehicle decisions:
:meth:`Planner.decide`); :meth:`Planner.scene` builds the spheres of many vehicles at once with
a visibility mask (a formation's plan and confirmation, the offline simulator). If they drifted
apart, a vehicle deciding alone and the same vehicle deciding in a formation would avoid
different things. So, for random scenes: every member of a formation evaluated on
:meth:`Planner.constraints` (the other members as §2.4 neighbours, other formations' vehicles
and the obstacles as obstacles) has the same feasible set, preferred set, target cost and
choice, bit for bit, as its row of one :meth:`Planner.scene` evaluation.

They differ in one band, which the scenes leave out (a known difference, not a choice: which
of the two is right is open): at the edge of ``detection_range_m``, :meth:`Planner.relevant`
measures the range to the sphere's surface before the margin (``radius_margin_m``) is added
and ``scene``'s mask after it, so a sphere whose surface is within ``[range, range + margin]``
of a vehicle counts in a scene and not in ``constraints``. Such spheres are dropped from the
inputs. Radii, margins and ages are multiples of 1/16, so that the two ways' sums of them
(taken in different orders) are exact.
"""

import numpy as np
from hypothesis import event, given, settings
from hypothesis import strategies as st

from companion.avoidance import AvoidanceParams, Planner, Spheres
from companion.avoidance._planner import extrapolate

SIXTEENTHS = st.integers(0, 32).map(lambda k: k / 16.0)
PLANNERS: dict[AvoidanceParams, Planner] = {}


def planner_for(params: AvoidanceParams) -> Planner:
    if params not in PLANNERS:
        PLANNERS[params] = Planner(params)
    return PLANNERS[params]


@st.composite
def scenes(draw: st.DrawFn) -> tuple[AvoidanceParams, dict[str, np.ndarray]]:
    params = AvoidanceParams(
        v_max_mps=8.0, accel_max_mps2=(5.0, 5.0, 5.0),
        accel_samples_per_axis=draw(st.sampled_from([6, 11])),
        detection_range_m=draw(st.sampled_from([15.0, 40.0, 500.0])),
        d_safe_m=draw(st.sampled_from([0.5, 1.0, 1.5])), d_th_m=draw(st.sampled_from([4.0, 8.0])),
        radius_margin_m=draw(st.sampled_from([0.0, 0.5, 1.0])),
        radius_growth_mps=draw(st.sampled_from([0.0, 1.0, 2.5])),
        horizon_s=draw(st.sampled_from([None, 4.0])),
        vehicle_horizon_s=draw(st.sampled_from([None, 5.0])),
        min_altitude_m=draw(st.sampled_from([None, 2.0])))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    members, others, obstacles = (draw(st.integers(1, 6)), draw(st.integers(0, 6)),
                                  draw(st.integers(0, 6)))
    seen = members + others
    centre = np.array([0.0, 0.0, -10.0])
    return params, {
        "seen_pos": centre + rng.uniform(-4.0, 4.0, (seen, 3)) * [1.0, 1.0, 0.5]
        + np.vstack([np.zeros((members, 3)), rng.uniform(-25.0, 25.0, (others, 3))]),
        "seen_vel": rng.uniform(-4.0, 4.0, (seen, 3)),
        "seen_radius": np.array([draw(SIXTEENTHS) for _ in range(seen)]) / 4.0,
        "seen_age": np.array([draw(SIXTEENTHS) for _ in range(seen)]) / 8.0,
        "seen_formation": np.concatenate([np.zeros(members, np.intp),
                                          rng.integers(1, 3, others)]),
        "drift": rng.normal(0.0, 0.3, (members, 3)),
        "target": centre + rng.uniform(-200.0, 200.0, (members, 3)),
        "obs_centre": centre + rng.uniform(-30.0, 30.0, (obstacles, 3)),
        "obs_vel": rng.uniform(-5.0, 5.0, (obstacles, 3)),
        "obs_radius": np.array([1.0 + draw(SIXTEENTHS) * 4.0 for _ in range(obstacles)]),
        "obs_age": np.array([draw(SIXTEENTHS) for _ in range(obstacles)]) / 8.0,
    }


def out_of_band(params: AvoidanceParams, spheres: Spheres, deciders: np.ndarray) -> np.ndarray:
    """Spheres whose surface, as both ways extrapolate it, is not in the band at the edge of
    the range where the two ways differ (see the module's docstring)."""
    moved = extrapolate(spheres, params)
    surface = (np.linalg.norm(moved.centre_ned_m[None] - deciders[:, None], axis=-1)
               - moved.radius_m[None])
    edge = params.detection_range_m
    band = (surface >= edge - 1e-6) & (surface <= edge + params.radius_margin_m + 1e-6)
    return ~band.any(axis=0)


@settings(max_examples=150, deadline=None)
@given(scenes())
def test_constraints_and_scene_give_the_same_candidates(scene) -> None:
    params, s = scene
    planner = planner_for(params)
    members = int(np.count_nonzero(s["seen_formation"] == 0))
    pos = s["seen_pos"][:members] + s["drift"]  # each member's fresh state, near its seen one
    vel = s["seen_vel"][:members] + s["drift"]
    obstacles = Spheres(s["obs_centre"], s["obs_vel"], s["obs_radius"], s["obs_age"])
    obstacles = obstacles.select(out_of_band(params, obstacles, pos))
    # Other formations' vehicles as one vehicle sees them: cooperative, d_safe wider.
    cooperative = Spheres(s["seen_pos"], s["seen_vel"], s["seen_radius"] + params.d_safe_m,
                          s["seen_age"], np.ones(len(s["seen_age"]), dtype=bool))
    keep = out_of_band(params, cooperative, pos) | (s["seen_formation"] == 0)
    seen = Spheres(s["seen_pos"], s["seen_vel"], s["seen_radius"], s["seen_age"]).select(keep)
    seen_formation = s["seen_formation"][keep]
    cooperative = cooperative.select(keep & (s["seen_formation"] != 0))
    near = np.linalg.norm(extrapolate(seen, params).centre_ned_m[None] - pos[:, None], axis=-1)
    if np.any(np.abs(near - params.d_th_m) < 1e-6):  # the d_th edge: norm vs squared norm
        return

    spheres, visible = planner.scene(pos, vel, np.zeros(members, np.intp), seen, seen_formation,
                                     np.arange(members), obstacles)
    batch = planner.evaluate(pos, vel, s["target"], spheres, visible)
    batch_choice = planner.choose(batch)
    event(f"some candidate blocked: {bool((~batch.feasible).any())}")
    event(f"cooperative pairs: {bool(batch.pairs.cooperative.any())}")
    event(f"plain pairs: {bool((~batch.pairs.cooperative).any())}")
    for i in range(members):
        neighbours = seen.select((seen_formation == 0) & (np.arange(len(seen)) != i))
        alone = planner.evaluate(pos[i], vel[i], s["target"][i], planner.constraints(
            pos[i], Spheres.concat(obstacles, cooperative), neighbours))
        choice = planner.choose(alone)
        assert np.array_equal(alone.feasible[0], batch.feasible[i])
        assert np.array_equal(alone.preferred[0], batch.preferred[i])
        assert np.array_equal(alone.cost[0], batch.cost[i])
        assert (int(choice[0][0]), bool(choice[1][0])) == (int(batch_choice[0][i]),
                                                           bool(batch_choice[1][i]))


def test_the_scenes_constrain_something() -> None:
    """The agreement above is not vacuous: a scene's spheres block candidates of both kinds
    (plain cones of near members, reciprocal cones of other vehicles) and obstacles."""
    planner = planner_for(AvoidanceParams(v_max_mps=8.0, accel_max_mps2=(5.0, 5.0, 5.0)))
    pos, vel = np.array([[0.0, 0.0, -10.0]]), np.zeros((1, 3))  # hovering: cones in every way
    # Itself, a member 3 m east, another formation's vehicle 8 m west; an obstacle 15 m north.
    seen = Spheres(pos + [[0.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, -8.0, 0.0]], np.zeros((3, 3)),
                   np.zeros(3), np.zeros(3))
    obstacles = Spheres(pos + [[15.0, 0.0, 0.0]], np.zeros((1, 3)), np.array([3.0]))
    spheres, visible = planner.scene(pos, vel, np.zeros(1, np.intp), seen,
                                     np.array([0, 0, 1]), np.array([0]), obstacles)
    assert visible[0].sum() == 3  # the obstacle, the near member, the other vehicle
    full = planner.evaluate(pos, vel, pos + [200.0, 0, 0], spheres, visible)
    for drop in range(3):
        fewer = visible.copy()
        fewer[0, np.flatnonzero(visible[0])[drop]] = False
        assert (planner.evaluate(pos, vel, pos + [200.0, 0, 0], spheres, fewer).feasible.sum()
                > full.feasible.sum())
