"""Scenario files (TOML): the contract shared by the offline simulator, the live runner and the
companion's own limits.

Parsing is strict: an unknown key or a value of the wrong type is an error naming the file and
the key path (``$.limits.v_max``), before anything flies. The schema is documented key by key
in the README; positions are local NED metres as PX4 uses them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np

from .avoidance import AvoidanceParams, Spheres, Strategy
from .catalog import bundled_names, resolve
from .structs import Strict as _Strict  # the one strict base of every schema

Triple = tuple[float, float, float]


class ScenarioError(ValueError):
    """A scenario or config file that cannot be used; the message names the file and key."""


class ScenarioInfo(_Strict):
    name: str
    duration_s: float
    dt_s: float = 0.05
    comm_delay_s: float = 0.0
    strategy: Strategy = "keep"
    arrival_radius_m: float = 2.0
    seed: int = 0
    #: Ours: false flies straight at the targets (used to show that a scenario really collides).
    avoidance: bool = True
    #: Ours: why the scenario looks the way it does.
    description: str = ""


_DEFAULT = AvoidanceParams()


class Limits(_Strict):
    """The ``[limits]`` table: the paper's limits, plus our switches (all optional).

    The defaults are :class:`AvoidanceParams`' (one declaration of them).
    """

    v_min: float = _DEFAULT.v_min_mps
    v_max: float = _DEFAULT.v_max_mps
    accel_max: Triple = _DEFAULT.accel_max_mps2
    accel_samples_per_axis: int = _DEFAULT.accel_samples_per_axis
    detection_range_m: float = _DEFAULT.detection_range_m
    d_safe_m: float = _DEFAULT.d_safe_m
    d_th_m: float = _DEFAULT.d_th_m
    horizon_s: float | None = _DEFAULT.horizon_s
    radius_margin_m: float = _DEFAULT.radius_margin_m
    radius_growth_mps: float = _DEFAULT.radius_growth_mps
    target_point: Literal["paper", "stopping"] = _DEFAULT.target_point
    extrapolate: bool = _DEFAULT.extrapolate
    formation_release_m: float = _DEFAULT.formation_release_m
    shape_gain: float = _DEFAULT.shape_gain
    #: Ours: other vehicles' cones count from when they could be reached within this time.
    vehicle_horizon_s: float | None = _DEFAULT.vehicle_horizon_s
    #: Ours: the floor and ceiling of every candidate's stopping path, metres up from d = 0.
    min_altitude_m: float | None = _DEFAULT.min_altitude_m
    max_altitude_m: float | None = _DEFAULT.max_altitude_m

    def to_params(self, decision_dt_s: float) -> AvoidanceParams:
        return AvoidanceParams(
            v_min_mps=self.v_min, v_max_mps=self.v_max, accel_max_mps2=self.accel_max,
            accel_samples_per_axis=self.accel_samples_per_axis,
            detection_range_m=self.detection_range_m, d_safe_m=self.d_safe_m,
            d_th_m=self.d_th_m, decision_dt_s=decision_dt_s, horizon_s=self.horizon_s,
            radius_margin_m=self.radius_margin_m, radius_growth_mps=self.radius_growth_mps,
            target_point=self.target_point, extrapolate=self.extrapolate,
            formation_release_m=self.formation_release_m, shape_gain=self.shape_gain,
            vehicle_horizon_s=self.vehicle_horizon_s, min_altitude_m=self.min_altitude_m,
            max_altitude_m=self.max_altitude_m)


class VehicleSpec(_Strict):
    id: int
    start: Triple
    target: Triple
    velocity: Triple = (0.0, 0.0, 0.0)
    #: Ours: the formation this vehicle flies in (default: all unnamed vehicles are one).
    formation: str | None = None


class ObstacleSpec(_Strict):
    id: str
    radius_m: float
    start: Triple
    velocity: Triple = (0.0, 0.0, 0.0)


class Environment(_Strict):
    """The ``[environment]`` table: wind, gusts and sensor noise of the PX4 emulator
    (``fleet-sim vehicles --scenario``), seeded by ``scenario.seed``; the offline simulator
    does not model them."""

    wind_ned_mps: Triple = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0
    gust_time_constant_s: float = 2.0
    position_noise_std_m: float = 0.0
    velocity_noise_std_mps: float = 0.0


class Scenario(_Strict):
    scenario: ScenarioInfo
    limits: Limits = Limits()
    vehicles: list[VehicleSpec] = []
    obstacles: list[ObstacleSpec] = []
    environment: Environment = Environment()

    @property
    def name(self) -> str:
        return self.scenario.name

    def params(self) -> AvoidanceParams:
        return self.limits.to_params(self.scenario.dt_s)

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
        raise ScenarioError(f"{path}: no such scenario file, and no bundled scenario of that "
                            f"name (bundled: {', '.join(bundled_names('scenarios'))})") from exc
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise ScenarioError(f"{path}: {exc}") from exc
    problems = _check(scenario)
    if problems:
        raise ScenarioError(f"{path}: " + "; ".join(problems))
    return scenario


def _check(s: Scenario) -> list[str]:
    problems = []
    info = s.scenario
    if not (info.duration_s > 0 and info.dt_s > 0 and info.dt_s <= info.duration_s):
        problems.append("$.scenario: need 0 < dt_s <= duration_s")
    if info.comm_delay_s < 0 or info.arrival_radius_m <= 0:
        problems.append("$.scenario: comm_delay_s must be >= 0 and arrival_radius_m > 0")
    try:
        s.params()
    except ValueError as exc:
        problems.append(f"$.limits: {exc}")
    if not s.vehicles:
        problems.append("$.vehicles: at least one [[vehicles]] entry is needed")
    ids = [v.id for v in s.vehicles]
    if len(set(ids)) != len(ids):
        problems.append(f"$.vehicles: ids must be unique, got {ids}")
    if any(i < 0 for i in ids):
        problems.append("$.vehicles: ids must be >= 0 (vehicle i flies MAVLink sysid i+1)")
    obstacle_ids = [o.id for o in s.obstacles]
    if len(set(obstacle_ids)) != len(obstacle_ids):
        problems.append(f"$.obstacles: ids must be unique, got {obstacle_ids}")
    for kind, items in (("vehicles", s.vehicles), ("obstacles", s.obstacles)):
        for i, item in enumerate(items):
            numbers = [x for f in item.__struct_fields__ for x in _numbers(getattr(item, f))]
            if not all(math.isfinite(x) for x in numbers):
                problems.append(f"$.{kind}[{i}]: every number must be finite")
    lim = s.limits
    for key in ("min_altitude_m", "max_altitude_m"):
        value = getattr(lim, key)
        if value is not None and not (math.isfinite(value) and -1e4 <= value <= 1e5):
            problems.append(f"$.limits.{key}: must be a finite altitude in metres, got {value}")
    if lim.vehicle_horizon_s is not None and not (math.isfinite(lim.vehicle_horizon_s)
                                                  and 0.0 < lim.vehicle_horizon_s <= 3600.0):
        problems.append("$.limits.vehicle_horizon_s: must be in (0, 3600] seconds, got "
                        f"{lim.vehicle_horizon_s}")
    if any(v.formation is not None and not v.formation.strip() for v in s.vehicles):
        problems.append("$.vehicles: formation must be a non-empty name (or left out)")
    if any(o.radius_m <= 0 for o in s.obstacles):
        problems.append("$.obstacles: radius_m must be > 0")
    env = s.environment
    env_numbers = [x for f in env.__struct_fields__ for x in _numbers(getattr(env, f))]
    if not all(math.isfinite(x) for x in env_numbers):
        problems.append("$.environment: every number must be finite")
    elif min(env.gust_std_mps, env.position_noise_std_m, env.velocity_noise_std_mps) < 0 \
            or env.gust_time_constant_s <= 0:
        problems.append("$.environment: gust and noise strengths must be >= 0 and gust_time_constant_s > 0")
    return problems


def _numbers(value: object) -> list[float]:
    if isinstance(value, bool):
        return []
    if isinstance(value, (int, float)):
        return [float(value)]
    if isinstance(value, tuple):
        return [float(x) for x in value]
    return []
