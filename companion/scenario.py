"""Scenario files (TOML): the contract shared by the offline simulator, the live runner and the
companion's own limits.

Parsing is strict: an unknown key or a value of the wrong type is an error naming the file and
the key path (``$.limits.v_max``), before anything flies. The schema is documented key by key
in the README; positions are local NED metres as PX4 uses them.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

from .avoidance import AvoidanceParams, Spheres, Strategy
from .catalog import not_found, resolve
from .geofence import FenceSpec
from .structs import Strict as _Strict  # the one strict base of every schema


def bounded(lo: float, hi: float, *, above: bool = False) -> object:
    """A float in ``[lo, hi]`` (``(lo, hi]`` when ``above``): NaN and inf fail every bound."""
    return Annotated[float, msgspec.Meta(gt=lo, le=hi) if above else msgspec.Meta(ge=lo, le=hi)]


#: Bounds of every number that enters (exit 2 naming the key otherwise). NaN fails them all,
#: so nothing non-finite reaches the avoidance core, where it would quietly switch it off.
Coordinate = bounded(-1e7, 1e7)  # local NED m (or lat/lon/alt): finite, within 10,000 km
Triple = tuple[Coordinate, Coordinate, Coordinate]
Positive = tuple[bounded(0.0, 100.0, above=True), bounded(0.0, 100.0, above=True),
                 bounded(0.0, 100.0, above=True)]
#: A Zenoh key chunk: no ``/``, wildcards (``*``, ``$``), ``?``, ``#`` or spaces, not empty.
KEY_CHUNK_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$"
KeyChunk = Annotated[str, msgspec.Meta(pattern=KEY_CHUNK_PATTERN)]
#: Largest candidate grid per axis: 41³ = 68,921 accelerations (the default 11 gives 1331);
#: the cone test holds a few (candidates × objects) float arrays, so this bounds its memory.
MAX_SAMPLES_PER_AXIS = 41
#: Estimated bytes of the cone test's arrays: candidates × objects × this (see _check).
BYTES_PER_CANDIDATE_OBJECT = 64
MAX_CONE_BYTES = 2**30


class ScenarioError(ValueError):
    """A scenario or config file that cannot be used; the message names the file and key."""


class ScenarioInfo(_Strict):
    #: Part of the fleet's key expressions in a live run, so a valid Zenoh key chunk.
    name: KeyChunk
    duration_s: bounded(0.0, 3600.0, above=True)
    dt_s: bounded(0.001, 1.0) = 0.05
    comm_delay_s: bounded(0.0, 10.0) = 0.0
    strategy: Strategy = "keep"
    arrival_radius_m: bounded(0.0, 1000.0, above=True) = 2.0
    seed: Annotated[int, msgspec.Meta(ge=0, le=2**32 - 1)] = 0
    #: Ours: false flies straight at the targets (used to show that a scenario really collides).
    avoidance: bool = True
    #: Ours: why the scenario looks the way it does.
    description: str = ""


_DEFAULT = AvoidanceParams()


class Limits(_Strict):
    """The ``[limits]`` table: the paper's limits, plus our switches (all optional).

    The defaults are :class:`AvoidanceParams`' (one declaration of them); the bounds are the
    file's (NaN and inf fail every one of them).
    """

    v_min: bounded(0.0, 100.0) = _DEFAULT.v_min_mps
    v_max: bounded(0.0, 100.0, above=True) = _DEFAULT.v_max_mps
    accel_max: Positive = _DEFAULT.accel_max_mps2
    #: Ours: the acceleration (per axis, m/s^2) the airframe tracks closely enough for the
    #: margins, identified from its response (docs/airframe-response.md); the selection samples
    #: within the smaller of this and ``accel_max``. None: ``accel_max`` (a vehicle that flies
    #: what it is told, as the offline point mass does).
    accel_tracked: Positive | None = None
    accel_samples_per_axis: Annotated[int, msgspec.Meta(ge=2, le=MAX_SAMPLES_PER_AXIS)] = \
        _DEFAULT.accel_samples_per_axis
    detection_range_m: bounded(0.0, 1e5, above=True) = _DEFAULT.detection_range_m
    d_safe_m: bounded(0.0, 100.0, above=True) = _DEFAULT.d_safe_m
    d_th_m: bounded(0.0, 1000.0, above=True) = _DEFAULT.d_th_m
    horizon_s: bounded(0.0, 1e5, above=True) | None = _DEFAULT.horizon_s
    radius_margin_m: bounded(0.0, 100.0) = _DEFAULT.radius_margin_m
    #: Ours: added to ``radius_margin_m``: how far the airframe misses the reference its
    #: setpoints fly, identified from its response (docs/airframe-response.md).
    tracking_margin_m: bounded(0.0, 100.0) = 0.0
    #: Ours: a member of one's own formation is seen within ``max(d_th_m, relative speed x
    #: d_th_lead_s)``: how long the airframe needs, lag included, to get out of a fast
    #: neighbour's way (docs/airframe-response.md). 0: ``d_th_m`` alone, as the paper.
    d_th_lead_s: bounded(0.0, 100.0) = _DEFAULT.d_th_lead_s
    radius_growth_mps: bounded(0.0, 100.0) = _DEFAULT.radius_growth_mps
    target_point: Literal["paper", "stopping"] = _DEFAULT.target_point
    extrapolate: bool = _DEFAULT.extrapolate
    formation_release_m: bounded(0.0, 1e5) = _DEFAULT.formation_release_m
    shape_gain: bounded(0.0, 100.0) = _DEFAULT.shape_gain
    #: Ours: other vehicles' cones count from when they could be reached within this time.
    vehicle_horizon_s: bounded(0.0, 3600.0, above=True) | None = _DEFAULT.vehicle_horizon_s
    #: Ours: the floor and ceiling of every candidate's stopping path, metres up from d = 0.
    min_altitude_m: bounded(-1e4, 1e5) | None = _DEFAULT.min_altitude_m
    max_altitude_m: bounded(-1e4, 1e5) | None = _DEFAULT.max_altitude_m

    @property
    def selected_accel_max(self) -> tuple[float, float, float]:
        """The acceleration box the selection samples: ``accel_max`` within ``accel_tracked``."""
        if self.accel_tracked is None:
            return self.accel_max
        return tuple(min(a, t) for a, t in zip(self.accel_max, self.accel_tracked))  # type: ignore[return-value]

    def to_params(self, decision_dt_s: float) -> AvoidanceParams:
        return AvoidanceParams(
            v_min_mps=self.v_min, v_max_mps=self.v_max, accel_max_mps2=self.selected_accel_max,
            accel_samples_per_axis=self.accel_samples_per_axis,
            detection_range_m=self.detection_range_m, d_safe_m=self.d_safe_m,
            d_th_m=self.d_th_m, decision_dt_s=decision_dt_s, horizon_s=self.horizon_s,
            radius_margin_m=self.radius_margin_m + self.tracking_margin_m,
            radius_growth_mps=self.radius_growth_mps,
            target_point=self.target_point, extrapolate=self.extrapolate,
            formation_release_m=self.formation_release_m, shape_gain=self.shape_gain,
            vehicle_horizon_s=self.vehicle_horizon_s, min_altitude_m=self.min_altitude_m,
            max_altitude_m=self.max_altitude_m, d_th_lead_s=self.d_th_lead_s)


class VehicleSpec(_Strict):
    id: Annotated[int, msgspec.Meta(ge=0, le=10**6)]
    start: Triple
    #: Required unless the vehicle's formation has a ``[[routes]]`` entry; then it is filled
    #: in on load as the route's last waypoint plus the vehicle's slot (given: must equal it).
    target: Triple | None = None
    velocity: Triple = (0.0, 0.0, 0.0)
    #: Ours: the formation this vehicle flies in (default: all unnamed vehicles are one).
    formation: str | None = None


class ObstacleSpec(_Strict):
    #: Part of the obstacle's key expression (``fleet/<fleet>/obstacles/<id>``).
    id: KeyChunk
    radius_m: bounded(0.0, 1e4, above=True)
    start: Triple
    velocity: Triple = (0.0, 0.0, 0.0)


Speed = bounded(-100.0, 100.0)  # m/s, per axis

#: Most waypoints in one route (a route travels in one bus payload).
MAX_WAYPOINTS = 1000
#: Most slots in one shape.
MAX_SLOTS = 1000


class WaypointSpec(_Strict):
    """One waypoint of a route: where the formation's reference point goes (fleet frame,
    local NED m), and how (:mod:`companion.routes`)."""

    ned_m: Triple
    #: The leg to this waypoint is flown at most this fast (default: ``v_max``; not above it).
    speed_mps: bounded(0.0, 100.0, above=True) | None = None
    #: Once every member is within its acceptance radius, the formation stays this long.
    hold_s: bounded(0.0, 3600.0) = 0.0
    #: A member is at this waypoint within this distance of its slot (default: the
    #: arrival radius, ``arrival_radius_m``).
    acceptance_radius_m: bounded(0.0, 1000.0, above=True) | None = None


class RouteSpec(_Strict):
    """``[[routes]]``: the route of one formation and its shape (docs/operations.md)."""

    #: The formation flying it ("" or left out: the unnamed one).
    formation: str = ""
    waypoints: Annotated[list[WaypointSpec], msgspec.Meta(min_length=1,
                                                          max_length=MAX_WAYPOINTS)] = []
    #: Each member's slot: its offset from the reference point, NED m (not turned with the
    #: leg), in member order (sorted ids). Default: the members' targets' offsets from their
    #: centroid, or (no targets) their starts' offsets from theirs.
    shape: Annotated[list[Triple], msgspec.Meta(max_length=MAX_SLOTS)] | None = None


class Environment(_Strict):
    """The ``[environment]`` table: wind, gusts and sensor noise of the PX4 emulator
    (``fleet-sim vehicles --scenario``), seeded by ``scenario.seed``; the offline simulator
    does not model them."""

    wind_ned_mps: tuple[Speed, Speed, Speed] = (0.0, 0.0, 0.0)
    gust_std_mps: bounded(0.0, 50.0) = 0.0
    gust_time_constant_s: bounded(0.0, 3600.0, above=True) = 2.0
    position_noise_std_m: bounded(0.0, 100.0) = 0.0
    velocity_noise_std_mps: bounded(0.0, 50.0) = 0.0


class Scenario(_Strict):
    scenario: ScenarioInfo
    limits: Limits = Limits()
    vehicles: list[VehicleSpec] = []
    obstacles: list[ObstacleSpec] = []
    environment: Environment = Environment()
    routes: list[RouteSpec] = []
    #: Where the vehicles may fly (docs/geofence.md): no stopping path leaves it.
    fence: FenceSpec = FenceSpec()

    @property
    def name(self) -> str:
        return self.scenario.name

    def params(self) -> AvoidanceParams:
        """The core's parameters: the ``[limits]`` and the ``[fence]`` (left out while it
        has a problem, which the scenario's check names)."""
        fence = None if self.fence.problems() else self.fence.to_fence()
        return replace(self.limits.to_params(self.scenario.dt_s), fence=fence)

    def formation_labels(self) -> np.ndarray:
        """Each vehicle's formation as an integer, in vehicle order: the ``formation`` names
        (unnamed vehicles are one formation); with ``strategy = "independent"`` every vehicle
        is its own."""
        if self.scenario.strategy == "independent":
            return np.arange(len(self.vehicles))
        names = sorted({v.formation or "" for v in self.vehicles})
        return np.array([names.index(v.formation or "") for v in self.vehicles], dtype=np.intp)

    def obstacles_at(self, t_s: float) -> Spheres:
        """True obstacle state at time ``t_s`` (constant velocity from their starts)."""
        centre, vel = self.obstacle_paths(np.array([t_s]))
        return Spheres(centre[0], vel[0], np.array([o.radius_m for o in self.obstacles], dtype=float))

    def obstacle_paths(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True obstacle centres and velocities at the times ``t_s``: two (T, N, 3) arrays."""
        start = np.array([o.start for o in self.obstacles], dtype=float).reshape(-1, 3)
        vel = np.array([o.velocity for o in self.obstacles], dtype=float).reshape(-1, 3)
        return (start[None] + vel[None] * t_s[:, None, None],
                np.broadcast_to(vel, (len(t_s), *vel.shape)).copy())


def save_scenario(scenario: Scenario, path: str | Path) -> None:
    """Write ``scenario`` as TOML that :func:`load_scenario` reads back unchanged."""
    Path(path).write_bytes(msgspec.toml.encode(scenario))


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario file (or a bundled one by name, see :mod:`companion.catalog`);
    raises :class:`ScenarioError` saying what to fix."""
    path = resolve(path, "scenarios")
    try:
        scenario = msgspec.toml.decode(path.read_bytes(), type=Scenario)
    except FileNotFoundError as exc:
        raise ScenarioError(not_found(path, "scenarios")) from exc
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ScenarioError(f"{path}: {exc}{bound_hint(exc)}") from exc
    problems = _check(scenario)
    if problems:
        raise ScenarioError(f"{path}: " + "; ".join(problems))
    return with_routes(scenario)


def with_routes(scenario: Scenario) -> Scenario:
    """``scenario`` with every routed vehicle's ``target`` filled in (the route's last
    waypoint plus its slot) and every route's shape written out, so what is saved reads back
    as the same flight; ScenarioError saying what to fix."""
    from .routes import RouteError, scenario_routes

    try:
        routes = scenario_routes(scenario)
    except RouteError as exc:
        raise ScenarioError(str(exc)) from exc
    vehicles = [msgspec.structs.replace(v, target=routes[v.formation or ""].final_target(v.id))
                if v.target is None else v for v in scenario.vehicles]
    specs = [msgspec.structs.replace(r, shape=[routes[r.formation].slots[v]
                                               for v in routes[r.formation].members])
             for r in scenario.routes]
    return msgspec.structs.replace(scenario, vehicles=vehicles, routes=specs)


def bound_hint(exc: Exception) -> str:
    """What a failed bound means (for NaN the bare message only says ``Expected `float` >
    0.0``), and what a name may contain."""
    text = str(exc)
    if "Expected `float`" in text or "Expected `int`" in text:
        return " (every number must be finite and within the bounds in the README)"
    if repr(KEY_CHUNK_PATTERN)[1:-1] in text:
        return " (names are Zenoh key chunks: 1-64 letters, digits, '_', '.', '-')"
    return ""


def cone_bytes(limits: Limits, objects: int) -> int:
    """Rough memory of one cone test: every candidate against every object."""
    return limits.accel_samples_per_axis ** 3 * max(objects, 1) * BYTES_PER_CANDIDATE_OBJECT


def altitude_problems(points: dict[str, tuple[float, float, float] | None],
                      floor_m: float | None, ceiling_m: float | None) -> list[tuple[str, str]]:
    """(key, why) of each start or target below the floor (``min_altitude_m``, metres up from
    d = 0) or above the ceiling: the planner keeps every stopping path between them, so such a
    point is never reached (the vehicle holds at the floor and the flight fails)."""
    problems = []
    for key, point in points.items():
        if point is None:
            continue
        up_m = -point[2]
        if floor_m is not None and up_m < floor_m:
            problems.append((key, f"{key} {list(point)} is {up_m:g} m up (d = {point[2]:g}), "
                                  f"below the floor min_altitude_m = {floor_m:g} m: the vehicle "
                                  f"could never reach it; raise it (d <= {-floor_m:g}) or lower "
                                  f"the floor"))
        if ceiling_m is not None and up_m > ceiling_m:
            problems.append((key, f"{key} {list(point)} is {up_m:g} m up (d = {point[2]:g}), "
                                  f"above the ceiling max_altitude_m = {ceiling_m:g} m"))
    return problems



def _check(s: Scenario) -> list[str]:
    problems = []
    info = s.scenario
    if info.dt_s > info.duration_s:
        problems.append("$.scenario.dt_s: need dt_s <= duration_s")
    objects = len(s.vehicles) + len(s.obstacles)
    if cone_bytes(s.limits, objects) > MAX_CONE_BYTES:
        problems.append(f"$.limits.accel_samples_per_axis: {s.limits.accel_samples_per_axis}³ "
                        f"candidates against {objects} objects need about "
                        f"{cone_bytes(s.limits, objects) / 2**30:.1f} GiB per decision; use fewer "
                        f"samples (the default 11 gives 1331 candidates)")
    try:
        s.params()
    except ValueError as exc:
        problems.append(f"$.limits: {exc}")
    if not s.vehicles:
        problems.append("$.vehicles: at least one [[vehicles]] entry is needed")
    ids = [v.id for v in s.vehicles]
    if len(set(ids)) != len(ids):
        problems.append(f"$.vehicles: ids must be unique, got {ids}")
    obstacle_ids = [o.id for o in s.obstacles]
    if len(set(obstacle_ids)) != len(obstacle_ids):
        problems.append(f"$.obstacles: ids must be unique, got {obstacle_ids}")
    routed = {r.formation for r in s.routes}
    names = {v.formation or "" for v in s.vehicles}
    problems += [f"$.routes[{i}].formation: no vehicle flies in formation {r.formation!r} (the "
                 f"scenario's: {sorted(names)})" for i, r in enumerate(s.routes)
                 if r.formation not in names]
    for i, v in enumerate(s.vehicles):
        problems += [f"$.vehicles[{i}].{key}: {why}" for key, why in altitude_problems(
            {"start": v.start, "target": v.target}, s.limits.min_altitude_m,
            s.limits.max_altitude_m)]
        if v.target is None and (v.formation or "") not in routed:
            problems.append(f"$.vehicles[{i}].target: needed (or a [[routes]] entry for its "
                            f"formation {v.formation or ''!r})")
    problems += s.fence.problems()
    fence = None if s.fence.problems() else s.fence.to_fence()
    if fence is not None:
        from .geofence import fence_refusal

        for i, v in enumerate(s.vehicles):
            for key in ("start", "target"):
                why = fence_refusal(fence, {key: getattr(v, key)})
                if why is not None:
                    problems.append(f"$.vehicles[{i}].{key}: {why}")
    if any(v.formation is not None and not v.formation.strip() for v in s.vehicles):
        problems.append("$.vehicles: formation must be a non-empty name (or left out)")
    return problems
