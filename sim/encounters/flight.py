"""Fly a batch of encounters three ways: with the method, with no avoidance, with RVO2-3D.

The encounters of a batch fly side by side in one vectorised fleet step
(:func:`companion.avoidance.fleet_step`), each on its own slot of a grid far enough apart that
no vehicle sees another encounter's aircraft (:func:`~sim.encounters.model.slot_offset`): every
row of the core's evaluation depends on its own vehicle's spheres only, so each encounter flies
exactly as it would alone, and as ``fleet-sim offline`` replays its scenario file (a test
holds the two to the same positions).

The step is :func:`sim.offline.run_offline`'s, with two additions that the offline simulator
does not model: a lost state broadcast (``comm_loss``: the others keep the older state, which
ages) and position noise on what is seen (``position_noise_std_m``, drawn once per broadcast
so that a stale state keeps its error). Both are drawn from the encounter's own generator
``default_rng([seed, index, 1])``.

RVO2-3D (PyPI ``jt-pyrvo23d``) applies when every intruder is cooperative: it has no
non-cooperative moving obstacles. Each of its agents has half the method's kept distance as its
radius, sees the truth (no delay, loss or noise) and has no acceleration limit.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from companion.avoidance import FormationState, Planner, Spheres, fleet_step
from sim.metrics import segment_min_distance

from .model import Encounter, EncounterModel, draw_many, planner_of, slot_offset

__all__ = ["BatchResult", "fly_batch", "rvo_available"]

METHODS = ("method", "none", "rvo")


def rvo_available() -> bool:
    try:
        import rvo23d  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass
class _Batch:
    encounters: list[Encounter]
    start: np.ndarray
    velocity: np.ndarray
    target: np.ndarray
    labels: np.ndarray
    owner: np.ndarray  # each vehicle's encounter: its place in ``encounters``
    delay: np.ndarray  # steps, per vehicle
    obs_start: np.ndarray
    obs_velocity: np.ndarray
    obs_radius: np.ndarray
    obs_owner: np.ndarray
    obs_delay: np.ndarray


def _assemble(model: EncounterModel, encounters: list[Encounter], batch_size: int) -> _Batch:
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (
        "start", "velocity", "target", "labels", "owner", "delay", "os", "ov", "or", "oo", "od")}
    label = 0
    for place, enc in enumerate(encounters):
        slot = enc.index % batch_size
        off = slot_offset(model, slot, batch_size)
        v = len(enc.start)
        parts["start"].append(enc.start + off)
        parts["velocity"].append(enc.velocity)
        parts["target"].append(enc.target + off)
        parts["labels"].append(enc.group + label)
        label += int(enc.group.max()) + 1
        parts["owner"].append(np.full(v, place))
        parts["delay"].append(np.full(v, enc.delay_steps))
        o = len(enc.obstacle_start)
        parts["os"].append(enc.obstacle_start + off)
        parts["ov"].append(enc.obstacle_velocity)
        parts["or"].append(enc.obstacle_radius)
        parts["oo"].append(np.full(o, place))
        parts["od"].append(np.full(o, enc.delay_steps))
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return _Batch(encounters, cat["start"].reshape(-1, 3), cat["velocity"].reshape(-1, 3),
                  cat["target"].reshape(-1, 3), cat["labels"].astype(np.intp),
                  cat["owner"].astype(np.intp), cat["delay"].astype(np.intp),
                  cat["os"].reshape(-1, 3), cat["ov"].reshape(-1, 3), cat["or"].astype(float),
                  cat["oo"].astype(np.intp), cat["od"].astype(np.intp))


def _impairments(model: EncounterModel, seed: int, batch: _Batch, steps: int
                 ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Lost broadcasts (T+1, V) and position errors of vehicles (T+1, V, 3) and intruders
    (T+1, O, 3), each encounter's from its own generator (None: the model has none)."""
    if model.comm_loss == 0.0 and model.position_noise_std_m == 0.0:
        return None, None, None
    lost, nv, no = [], [], []
    for enc in batch.encounters:
        rng = np.random.default_rng([seed, enc.index, 1])
        v, o = len(enc.start), len(enc.obstacle_start)
        lost.append(rng.random((steps + 1, v)) < model.comm_loss)
        sigma = model.position_noise_std_m
        nv.append(rng.normal(0.0, sigma, (steps + 1, v, 3)) if sigma else np.zeros((steps + 1, v, 3)))
        no.append(rng.normal(0.0, sigma, (steps + 1, o, 3)) if sigma else np.zeros((steps + 1, o, 3)))
    return (np.concatenate(lost, axis=1), np.concatenate(nv, axis=1),
            np.concatenate(no, axis=1))


def _fly_method(model: EncounterModel, planner: Planner, b: _Batch, steps: int, seed: int,
                avoidance: bool) -> np.ndarray:
    """Vehicle positions (T+1, V, 3) on the step grid (as sim.offline.run_offline flies)."""
    dt = model.dt_s
    m = len(b.start)
    pos = np.zeros((steps + 1, m, 3))
    vel = np.zeros((steps + 1, m, 3))
    accel = np.zeros((steps + 1, m, 3))
    pos[0], vel[0] = b.start, b.velocity
    times = np.arange(steps + 1) * dt
    a_box = np.array((model.accel_max_mps2,) * 3)
    rows = np.arange(m)
    lost, noise_v, noise_o = _impairments(model, seed, b, steps) if avoidance else (None,) * 3
    last = np.zeros(m, dtype=np.intp)
    obs_cols = np.arange(len(b.obs_start))
    for k in range(steps):
        if avoidance:
            sample = k - b.delay
            got = sample >= 0
            if lost is not None:
                got &= ~lost[np.maximum(sample, 0), rows]
            last = np.where(got, sample, last)
            seen_pos = pos[last, rows]
            if noise_v is not None:
                seen_pos = seen_pos + noise_v[last, rows]
            snapshot = FormationState(seen_pos, vel[last, rows], b.target, (k - last) * dt,
                                      accel[last, rows])
            o_seen = np.maximum(k - b.obs_delay, 0)
            centre = b.obs_start + b.obs_velocity * times[o_seen][:, None]
            if noise_o is not None:
                centre = centre + noise_o[o_seen, obs_cols]
            obstacles = Spheres(centre.reshape(-1, 3), b.obs_velocity, b.obs_radius,
                                (k - o_seen) * dt)
            row = fleet_step(planner, snapshot, pos[k], vel[k], b.labels, obstacles,
                             model.strategy)  # type: ignore[arg-type]
            chosen = np.array([d.accel_ned_mps2 for d in row])
        else:
            ev = planner.evaluate(pos[k], vel[k], b.target, Spheres.empty())
            index, _ok = planner.choose(ev)
            chosen = planner.accels[index]
        accel[k] = np.clip(chosen, -a_box, a_box)
        vel[k + 1] = vel[k] + accel[k] * dt
        pos[k + 1] = pos[k] + 0.5 * (vel[k] + vel[k + 1]) * dt
    return pos


def _fly_rvo(model: EncounterModel, b: _Batch, which: np.ndarray, steps: int,
             nominal: np.ndarray) -> np.ndarray:
    """RVO2-3D positions (T+1, V, 3) of the vehicles ``which`` (others stay NaN).

    Each agent's preferred velocity leads it back onto its nominal path (the flight with no
    avoidance, ``nominal``), so both systems want the same flight and differ by how they
    avoid only."""
    import rvo23d

    dt = model.dt_s
    out = np.full((steps + 1, len(b.start), 3), np.nan)
    idx = np.flatnonzero(which)
    if not len(idx):
        return out
    radius = 0.5 * (model.d_safe_m + model.limits().radius_margin_m)
    sim = rvo23d.PyRVOSimulator(dt, model.rvo_neighbor_dist_m, model.rvo_max_neighbors,
                                model.rvo_time_horizon_s, radius, model.v_max_mps)
    for i in idx:
        sim.addAgent(tuple(map(float, b.start[i])))
    for a, i in enumerate(idx):
        sim.setAgentVelocity(a, tuple(map(float, b.velocity[i])))
    here = b.start[idx].copy()
    out[0, idx] = here
    for k in range(steps):
        to_goal = nominal[k + 1, idx] - here
        dist = np.linalg.norm(to_goal, axis=1)
        speed = np.minimum(model.v_max_mps, dist / dt)
        pref = to_goal * (speed / np.maximum(dist, 1e-9))[:, None]
        for a, v in enumerate(pref.tolist()):
            sim.setAgentPrefVelocity(a, (v[0], v[1], v[2]))
        sim.doStep()
        here = np.array([sim.getAgentPosition(a) for a in range(len(idx))])
        out[k + 1, idx] = here
    return out


@dataclass(frozen=True)
class BatchResult:
    """Per encounter of the batch (in index order): the smallest separation of each way of
    flying (NaN where it does not apply) and the encounter's description."""

    indices: list[int]
    #: method name -> (n,) smallest separation [m]: between two vehicles' centres, or a
    #: vehicle's centre and a non-cooperative intruder's surface; between steps too.
    min_separation_m: dict[str, list[float]]
    cooperative: list[list[bool]]
    angle_deg: list[list[float]]
    speed_mps: list[list[float]]
    cpa_offset_m: list[list[float]]
    delay_s: list[float]
    decide_s: float


def _min_separation(model: EncounterModel, b: _Batch, pos: np.ndarray, n: int) -> np.ndarray:
    """Smallest separation of each encounter of the batch (in the order of b.encounters)."""
    best = np.full(n, np.inf)
    owner = b.owner
    i, j = np.triu_indices(len(b.start), 1)
    same = owner[i] == owner[j]
    i, j = i[same], j[same]
    if len(i):
        rel = pos[:, i] - pos[:, j]
        d = np.fmin(np.linalg.norm(rel, axis=-1)[:-1], segment_min_distance(rel)).min(axis=0)
        with np.errstate(invalid="ignore"):  # NaN: vehicles RVO2-3D does not fly
            np.minimum.at(best, owner[i], d)
    if len(b.obs_start):
        t = (np.arange(len(pos)) * model.dt_s)[:, None, None]
        centre = b.obs_start[None] + b.obs_velocity[None] * t  # (T+1, O, 3)
        o_owner = b.obs_owner
        vv, oo = np.nonzero(owner[:, None] == o_owner[None, :])
        if len(vv):
            rel = pos[:, vv] - centre[:, oo]
            d = np.fmin(np.linalg.norm(rel, axis=-1)[:-1], segment_min_distance(rel)).min(axis=0)
            with np.errstate(invalid="ignore"):  # NaN: vehicles RVO2-3D does not fly
                np.minimum.at(best, o_owner[oo], d - b.obs_radius[oo])
    return best


def fly_batch(model: EncounterModel, seed: int, first: int, count: int, batch_size: int,
              with_rvo: bool = True) -> BatchResult:
    """Draw encounters ``first .. first + count - 1`` of ``seed`` and fly them, side by side,
    each way. ``first`` must be a multiple of ``batch_size`` and ``count <= batch_size``, so
    that an encounter's slot (and so its arithmetic) depends on its index only."""
    if first % batch_size or not 0 < count <= batch_size:
        raise ValueError("a batch starts at a multiple of batch_size and holds at most that many")
    encounters = draw_many(model, seed, list(range(first, first + count)))
    b = _assemble(model, encounters, batch_size)
    planner = planner_of(model)
    steps = model.steps()
    tick = time.perf_counter()
    seps = {"method": _min_separation(model, b, _fly_method(model, planner, b, steps, seed,
                                                            True), count)}
    decide_s = time.perf_counter() - tick
    nominal = _fly_method(model, planner, b, steps, seed, False)
    seps["none"] = _min_separation(model, b, nominal, count)
    rvo_ok = np.array([e.all_cooperative for e in encounters])
    if with_rvo and rvo_available() and rvo_ok.any():
        which = rvo_ok[b.owner]
        sep = _min_separation(model, b, _fly_rvo(model, b, which, steps, nominal), count)
        seps["rvo"] = np.where(rvo_ok, sep, np.nan)
    else:
        seps["rvo"] = np.full(count, np.nan)
    return BatchResult(
        [e.index for e in encounters], {k: v.tolist() for k, v in seps.items()},
        [list(e.cooperative) for e in encounters], [list(e.angle_deg) for e in encounters],
        [list(e.speed_mps) for e in encounters], [list(e.cpa_offset_m) for e in encounters],
        [e.delay_steps * model.dt_s for e in encounters], decide_s)
