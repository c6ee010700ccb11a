"""The encounter model: a documented, seeded distribution of encounters (docs/encounters.md).

An encounter is an ownship (``formation_size = 1``) or a formation flying north at its cruise
speed, and ``intruders`` other aircraft crossing it, each drawn independently: its heading
relative to the ownship, its speed and vertical rate, and its offset from the formation's
centre at the closest point of approach (CPA) of the straight-line flight, reached at
``time_to_cpa_s``. A cooperative intruder is another vehicle that flies the method (a
reciprocal cone for both); a non-cooperative one is a sphere that flies straight, seen by
sensing only (no avoidance on its side).

Encounter ``i`` of seed ``s`` is drawn from its own generator ``default_rng([s, i])``: the
same seed gives the same encounters in any order, on any worker, in any batch.

Why the cruise speed is ``v_max_mps`` for every vehicle that flies the method: the planner
chooses the acceleration whose next position is nearest the target, so a vehicle with a far
target flies at its speed limit. Non-cooperative intruders take any speed of their range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import msgspec
import numpy as np

from companion.avoidance import Planner, Spheres
from companion.scenario import Limits, ObstacleSpec, Scenario, ScenarioError, ScenarioInfo, VehicleSpec, bound_hint
from companion.structs import Strict

__all__ = ["MAX_COUNT", "Encounter", "EncounterModel", "EncounterModelError", "draw",
           "draw_many", "load_model", "slot_offset", "to_scenario"]

#: Largest number of encounters one run takes: 10^7, so that a typo is refused rather than
#: queued for weeks (10^7 pairwise encounters at 3.4 encounters/s, measured on two loaded
#: cores, would take 34 days).
MAX_COUNT = 10_000_000


class EncounterModelError(ScenarioError):
    """A model file or a count that cannot be used; the message names the key."""


def _f(lo: float, hi: float, *, above: bool = False) -> object:
    """A float in ``[lo, hi]`` (``(lo, hi]`` when ``above``): NaN and inf fail every bound."""
    return Annotated[float, msgspec.Meta(gt=lo, le=hi) if above else msgspec.Meta(ge=lo, le=hi)]


NonNegRange = tuple[_f(0.0, 1e4), _f(0.0, 1e4)]
RateRange = tuple[_f(-50.0, 50.0), _f(-50.0, 50.0)]
OffsetRange = tuple[_f(-1e3, 1e3), _f(-1e3, 1e3)]
AngleRange = tuple[_f(-360.0, 360.0), _f(-360.0, 360.0)]
SpeedRange = tuple[_f(0.0, 100.0, above=True), _f(0.0, 100.0, above=True)]
RadiusRange = tuple[_f(0.0, 1e3, above=True), _f(0.0, 1e3, above=True)]


class EncounterModel(Strict):
    """Every parameter of the model, with its default (the paper's setting, Wang & Hu §3).

    Ranges are ``[low, high]`` and drawn uniformly; a range of one value is fixed.
    """

    name: str = "pairwise"
    #: Vehicles flying the method together: 1 is a single ownship (pairwise encounters); 5 is
    #: the paper's cross (a centre and four at ``formation_spacing_m``); other sizes a grid.
    formation_size: Annotated[int, msgspec.Meta(ge=1, le=25)] = 1
    formation_spacing_m: _f(0.0, 1e3, above=True) = 10.0
    #: Intruders per encounter, each cooperative with probability ``cooperative_fraction``.
    intruders: Annotated[int, msgspec.Meta(ge=1, le=8)] = 1
    cooperative_fraction: _f(0.0, 1.0) = 0.5
    #: Heading of an intruder relative to the ownship's (0: same way, 180: head-on), degrees.
    crossing_angle_deg: AngleRange = (0.0, 360.0)
    #: Non-cooperative intruders' horizontal speed (cooperative ones cruise at v_max_mps).
    intruder_speed_mps: SpeedRange = (5.0, 20.0)
    #: Non-cooperative intruders' radius (separation is measured to their surface).
    intruder_radius_m: RadiusRange = (0.5, 0.5)
    #: Climb rates (positive up), m/s: the ownship or formation's, and each intruder's.
    vertical_rate_mps: RateRange = (-2.0, 2.0)
    intruder_vertical_rate_mps: RateRange = (-3.0, 3.0)
    #: Offset of an intruder from the formation's centre at the CPA of the straight-line
    #: flight, across the relative velocity: horizontal magnitude (side drawn at random) and
    #: the component in the vertical plane (signed).
    cpa_horizontal_m: NonNegRange = (0.0, 3.0)
    cpa_vertical_m: OffsetRange = (-1.5, 1.5)
    time_to_cpa_s: _f(0.0, 600.0, above=True) = 10.0
    duration_s: _f(0.0, 1200.0, above=True) = 20.0
    #: How old what a vehicle sees of the others and of intruders is (rounded to dt_s steps).
    comm_delay_s: NonNegRange = (0.1, 0.1)
    #: Probability that one state broadcast of a vehicle is lost (the others keep the older).
    comm_loss: _f(0.0, 0.99) = 0.0
    #: Standard deviation of the error on every position a vehicle sees (others, intruders).
    position_noise_std_m: _f(0.0, 100.0) = 0.0
    #: Encounters whose intruder closes slower than this are redrawn (they never meet).
    min_closing_speed_mps: _f(0.0, 100.0) = 2.0
    #: Encounters that start with an intruder nearer than this to a member or another
    #: intruder (judged on straight lines) are redrawn.
    min_start_separation_m: _f(0.0, 1e4) = 20.0
    altitude_m: _f(0.0, 1e4) = 100.0
    #: A collision: separation under this (the vehicles' own size); an NMAC is under d_safe_m.
    collision_distance_m: _f(0.0, 100.0, above=True) = 0.5
    #: The method's limits (the scenario file's [limits], see companion/scenario.py).
    dt_s: _f(0.001, 1.0) = 0.05
    v_max_mps: _f(0.0, 100.0, above=True) = 20.0
    accel_max_mps2: _f(0.0, 100.0, above=True) = 3.0
    d_safe_m: _f(0.0, 100.0, above=True) = 1.0
    d_th_m: _f(0.0, 1000.0, above=True) = 4.0
    detection_range_m: _f(0.0, 1e5, above=True) = 500.0
    strategy: str = "keep"
    #: RVO2-3D's parameters (the field notes'); its radius is half the method's kept distance.
    rvo_neighbor_dist_m: _f(0.0, 1e5, above=True) = 30.0
    rvo_max_neighbors: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 10
    rvo_time_horizon_s: _f(0.0, 1e3, above=True) = 5.0

    def limits(self) -> Limits:
        return Limits(v_max=self.v_max_mps, accel_max=(self.accel_max_mps2,) * 3,
                      detection_range_m=self.detection_range_m, d_safe_m=self.d_safe_m,
                      d_th_m=self.d_th_m)

    def delay_steps(self, delay_s: float) -> int:
        return int(round(delay_s / self.dt_s))

    def steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))


def _problems(m: EncounterModel) -> list[str]:
    out = []
    for key in ("crossing_angle_deg", "intruder_speed_mps", "intruder_radius_m",
                "vertical_rate_mps", "intruder_vertical_rate_mps", "cpa_horizontal_m",
                "cpa_vertical_m", "comm_delay_s"):
        lo, hi = getattr(m, key)
        if lo > hi:
            out.append(f"$.{key}: need low <= high, got [{lo:g}, {hi:g}]")
    for key in ("vertical_rate_mps",):
        if max(abs(v) for v in getattr(m, key)) >= m.v_max_mps:
            out.append(f"$.{key}: a climb rate must be below v_max_mps = {m.v_max_mps:g}")
    if m.intruder_speed_mps[1] > 100.0:
        out.append("$.intruder_speed_mps: at most 100 m/s")
    if m.time_to_cpa_s >= m.duration_s:
        out.append(f"$.time_to_cpa_s: must be below duration_s = {m.duration_s:g}")
    if m.dt_s > m.duration_s:
        out.append("$.dt_s: need dt_s <= duration_s")
    if m.comm_delay_s[1] > 10.0:
        out.append("$.comm_delay_s: at most 10 s")
    if m.strategy not in ("keep", "split", "independent"):
        out.append(f"$.strategy: one of keep, split, independent, got {m.strategy!r}")
    if m.collision_distance_m > m.d_safe_m:
        out.append(f"$.collision_distance_m: must not exceed d_safe_m = {m.d_safe_m:g}")
    return out


def load_model(path: str | Path | None) -> EncounterModel:
    """The model of a TOML file (every key optional, unknown keys refused), or the defaults."""
    if path is None:
        model = EncounterModel()
    else:
        try:
            model = msgspec.toml.decode(Path(path).read_bytes(), type=EncounterModel)
        except FileNotFoundError as exc:
            raise EncounterModelError(f"{path}: no such encounter model file") from exc
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            raise EncounterModelError(f"{path}: {exc}{bound_hint(exc)}") from exc
    problems = _problems(model)
    if problems:
        raise EncounterModelError(f"{path or 'encounter model'}: " + "; ".join(problems))
    return model


@dataclass(frozen=True)
class Encounter:
    """One drawn encounter in its own frame (the formation's centre starts at north 0, east
    0): vehicles fly the method (members first, then cooperative intruders), obstacles are the
    non-cooperative intruders."""

    index: int
    start: np.ndarray  # (V, 3)
    velocity: np.ndarray  # (V, 3)
    target: np.ndarray  # (V, 3)
    #: 0 for the formation's members, 1 + k for cooperative intruder k.
    group: np.ndarray  # (V,)
    obstacle_start: np.ndarray  # (O, 3)
    obstacle_velocity: np.ndarray  # (O, 3)
    obstacle_radius: np.ndarray  # (O,)
    delay_steps: int
    #: Per intruder: cooperative, crossing angle [deg], speed [m/s], CPA offset [m].
    cooperative: tuple[bool, ...]
    angle_deg: tuple[float, ...]
    speed_mps: tuple[float, ...]
    cpa_offset_m: tuple[float, ...]

    @property
    def all_cooperative(self) -> bool:
        return all(self.cooperative)


def _slots(m: EncounterModel) -> np.ndarray:
    s, n = m.formation_spacing_m, m.formation_size
    if n == 1:
        return np.zeros((1, 3))
    if n == 5:  # the paper's cross: centre, ahead, right, behind, left
        return np.array([[0, 0, 0], [s, 0, 0], [0, s, 0], [-s, 0, 0], [0, -s, 0]], dtype=float)
    side = math.ceil(math.sqrt(n))
    grid = np.array([[s * (k // side), s * (k % side), 0.0] for k in range(n)])
    return grid - grid.mean(axis=0)


def _velocity(heading_deg: float, horizontal_mps: float, climb_mps: float) -> np.ndarray:
    h = math.radians(heading_deg)
    return np.array([horizontal_mps * math.cos(h), horizontal_mps * math.sin(h), -climb_mps])


def _u(rng: np.random.Generator, pair: tuple[float, float]) -> float:
    lo, hi = pair
    return float(lo if lo == hi else rng.uniform(lo, hi))


#: Draws of one encounter before the model is declared unable to give one.
MAX_TRIES = 1000


@dataclass(frozen=True)
class _Plan:
    """An encounter's random draws, before its aircraft are placed on their paths."""

    index: int
    delay_s: float
    v_own: np.ndarray
    #: Per intruder: cooperative, angle [deg], speed [m/s], velocity (3,), offset at CPA
    #: (3,), radius [m].
    intruders: list[tuple[bool, float, float, np.ndarray, np.ndarray, float]]


def _plan(m: EncounterModel, seed: int, index: int) -> _Plan:
    """The draws of encounter ``index`` from ``default_rng([seed, index])``, redrawn (from the
    same generator) while an intruder closes too slowly or two aircraft start too near (both
    judged on straight lines)."""
    rng = np.random.default_rng([seed, index])
    delay = _u(rng, m.comm_delay_s)
    centre0 = np.array([0.0, 0.0, -m.altitude_m])
    members = centre0 + _slots(m)
    t = m.time_to_cpa_s
    for _ in range(MAX_TRIES):
        climb = _u(rng, m.vertical_rate_mps)
        v_own = _velocity(0.0, math.sqrt(m.v_max_mps ** 2 - climb ** 2), climb)
        intruders = []
        for _k in range(m.intruders):
            coop = bool(rng.random() < m.cooperative_fraction)
            angle = _u(rng, m.crossing_angle_deg)
            climb_i = _u(rng, m.intruder_vertical_rate_mps)
            if coop:
                climb_i = float(np.clip(climb_i, -0.9 * m.v_max_mps, 0.9 * m.v_max_mps))
                speed, radius = math.sqrt(m.v_max_mps ** 2 - climb_i ** 2), 0.0
            else:
                speed, radius = _u(rng, m.intruder_speed_mps), _u(rng, m.intruder_radius_m)
            v_i = _velocity(angle, speed, climb_i)
            side = 1.0 if rng.random() < 0.5 else -1.0
            h_off = side * _u(rng, m.cpa_horizontal_m)
            v_off = _u(rng, m.cpa_vertical_m)
            rel = v_i - v_own
            closing = float(np.linalg.norm(rel))
            if closing < max(m.min_closing_speed_mps, 1e-6):
                break
            u = rel / closing
            e1 = np.cross([0.0, 0.0, 1.0], u)
            if np.linalg.norm(e1) < 1e-6:  # a purely vertical closing: any horizontal axis
                e1 = np.array([0.0, 1.0, 0.0])
            e1 /= np.linalg.norm(e1)
            offset = h_off * e1 + v_off * np.cross(u, e1)
            intruders.append((coop, angle, speed, v_i, offset, radius))
        else:
            starts = [centre0 + (v_own - x[3]) * t + x[4] for x in intruders]
            if _apart(members, np.array(starts), np.array([x[5] for x in intruders]),
                      m.min_start_separation_m):
                return _Plan(index, delay, v_own, intruders)
    raise EncounterModelError(
        f"encounter model: no encounter in {MAX_TRIES} draws meets min_closing_speed_mps "
        f"and min_start_separation_m; widen crossing_angle_deg or lower them")


def draw_many(model: EncounterModel, seed: int, indices: list[int]) -> list[Encounter]:
    """Encounters ``indices`` of ``seed``, each from its own generator: the same encounter
    whatever else is drawn with it (the paths are flown row by row, rows independent)."""
    m = model
    plans = [_plan(m, seed, i) for i in indices]
    wanted = [p.v_own for p in plans] + [x[3] for p in plans for x in p.intruders if x[0]]
    at, _vel = unequipped(m, np.array(wanted).reshape(-1, 3))
    own_at = at[:len(plans)]
    coop_at = iter(at[len(plans):])
    centre0 = np.array([0.0, 0.0, -m.altitude_m])
    members = centre0 + _slots(m)
    out = []
    for j, p in enumerate(plans):
        coop_i, non = [], []
        for coop, _a, _s, v_i, offset, radius in p.intruders:
            # Placed so that, flying with no avoidance (a straight line for a non-cooperative
            # intruder, the method's own guidance for the others), it is ``offset`` from the
            # formation's centre at time_to_cpa_s.
            reach = next(coop_at) if coop else v_i * m.time_to_cpa_s
            start_i = centre0 + own_at[j] + offset - reach
            (coop_i if coop else non).append((start_i, v_i, radius))
        start = np.vstack([members, *[x[0] for x in coop_i]]).reshape(-1, 3)
        velocity = np.vstack([np.tile(p.v_own, (len(members), 1)),
                              *[x[1] for x in coop_i]]).reshape(-1, 3)
        group = np.array([0] * len(members) + [1 + k for k in range(len(coop_i))], dtype=np.intp)
        out.append(Encounter(
            p.index, start, velocity, far_target(m, start, velocity), group,
            np.array([x[0] for x in non], dtype=float).reshape(-1, 3),
            np.array([x[1] for x in non], dtype=float).reshape(-1, 3),
            np.array([x[2] for x in non], dtype=float), m.delay_steps(p.delay_s),
            tuple(x[0] for x in p.intruders), tuple(x[1] for x in p.intruders),
            tuple(x[2] for x in p.intruders),
            tuple(float(np.linalg.norm(x[4])) for x in p.intruders)))
    return out


def draw(model: EncounterModel, seed: int, index: int) -> Encounter:
    """Encounter ``index`` of ``seed`` (as :func:`draw_many` draws it)."""
    return draw_many(model, seed, [index])[0]


_PLANNERS: dict[str, Planner] = {}


def planner_of(model: EncounterModel) -> Planner:
    """The method's planner for ``model`` (one per process and parameter set)."""
    params = model.limits().to_params(model.dt_s)
    key = repr(params)
    if key not in _PLANNERS:
        _PLANNERS[key] = Planner(params)
    return _PLANNERS[key]


def far_target(model: EncounterModel, start: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """A target that a vehicle at ``velocity`` flies toward without turning (never reached).

    The planner steers the point where the vehicle would stop (braking per axis) to the
    target, so the target is moved by that offset; a diagonal flight still bends a little
    (the offset is not linear in the velocity), which :func:`unequipped` measures."""
    far_s = model.duration_s + 30.0
    return start + velocity * far_s + velocity * np.abs(velocity) * (0.5 / model.accel_max_mps2)


def unequipped(model: EncounterModel, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Displacements and velocities (N, 3) at ``time_to_cpa_s`` of vehicles that start at
    ``velocity`` (N, 3) and fly the method's guidance with nothing to avoid (as ``fleet-sim
    offline --no-avoidance`` flies it): the drawn CPA offsets are placed on these paths."""
    planner = planner_of(model)
    dt = model.dt_s
    vel = np.asarray(velocity, dtype=float).reshape(-1, 3).copy()
    pos = np.tile([0.0, 0.0, -model.altitude_m], (len(vel), 1))
    start = pos.copy()
    target = far_target(model, pos, vel)
    a_box = np.array((model.accel_max_mps2,) * 3)
    for _ in range(int(round(model.time_to_cpa_s / dt))):
        ev = planner.evaluate(pos, vel, target, Spheres.empty())
        index, _ok = planner.choose(ev)
        a = np.clip(planner.accels[index], -a_box, a_box)
        new_vel = vel + a * dt
        pos = pos + 0.5 * (vel + new_vel) * dt
        vel = new_vel
    return pos - start, vel


def _apart(members: np.ndarray, intruders: np.ndarray, radii: np.ndarray, min_m: float) -> bool:
    """Every intruder at least ``min_m`` from every member and every other intruder."""
    d = np.linalg.norm(intruders[:, None] - members[None], axis=-1) - radii[:, None]
    if d.min() < min_m:
        return False
    between = np.linalg.norm(intruders[:, None] - intruders[None], axis=-1) - radii[:, None] - radii[None]
    np.fill_diagonal(between, np.inf)
    return bool(between.min() >= min_m)


def encounter_radius_m(model: EncounterModel) -> float:
    """A bound on how far any aircraft of an encounter gets from its formation's start."""
    m = model
    fastest = max(m.v_max_mps, m.intruder_speed_mps[1]) + max(
        abs(v) for v in (*m.intruder_vertical_rate_mps, *m.vertical_rate_mps))
    extent = float(np.abs(_slots(m)).max()) + max(abs(x) for x in (*m.cpa_horizontal_m,
                                                                    *m.cpa_vertical_m))
    return 2.0 * fastest * m.duration_s + extent + m.intruder_radius_m[1]


def slot_offset(model: EncounterModel, slot: int, batch_size: int) -> np.ndarray:
    """Where encounter ``slot`` of a batch flies: on a north-east grid, each two encounter
    radii plus the detection range (and 100 m) from the next, so that no vehicle ever sees an
    aircraft of another encounter and every encounter flies as it would alone."""
    spacing = 2.0 * encounter_radius_m(model) + model.detection_range_m + 100.0
    side = math.ceil(math.sqrt(batch_size))
    return np.array([spacing * (slot // side), spacing * (slot % side), 0.0])


def to_scenario(model: EncounterModel, enc: Encounter, offset: np.ndarray,
                name: str, description: str) -> Scenario:
    """The encounter as a scenario file (``fleet-sim offline`` replays it): at ``offset``,
    where it flew in its batch, so that the replay repeats the same arithmetic."""
    vehicles = [VehicleSpec(id=i, start=tuple(map(float, enc.start[i] + offset)),
                            target=tuple(map(float, enc.target[i] + offset)),
                            velocity=tuple(map(float, enc.velocity[i])),
                            formation="formation" if enc.group[i] == 0 else f"intruder{enc.group[i]}")
                for i in range(len(enc.start))]
    obstacles = [ObstacleSpec(id=f"intruder_nc{k}", radius_m=float(enc.obstacle_radius[k]),
                              start=tuple(map(float, enc.obstacle_start[k] + offset)),
                              velocity=tuple(map(float, enc.obstacle_velocity[k])))
                 for k in range(len(enc.obstacle_start))]
    info = ScenarioInfo(name=name, duration_s=model.duration_s, dt_s=model.dt_s,
                        comm_delay_s=enc.delay_steps * model.dt_s, strategy=model.strategy,
                        description=description)
    return Scenario(scenario=info, limits=model.limits(), vehicles=vehicles, obstacles=obstacles)
