"""PX4-like airframes for the offline simulator: each vehicle flies the companion's reference
law (:mod:`companion.reference`) through the emulator's closed-loop dynamics
(:mod:`sim.emulator.dynamics`, PX4's PositionControl in outline, with the airframe's drag and
tilt lag), so a scenario's margins on a vehicle that tracks as PX4 does come out in seconds,
deterministically, without processes.

What each step does, as the companion's tick does (``companion/daemon.py``):

- the tracking lag (measured as the daemon measures it, :class:`TrackingLag`) and the planned
  state (the reference the setpoints fly, where the vehicle will be one lag on);
- the decision for the planned state: the others' states and the obstacles as they were
  ``comm_delay_s`` ago, looked at one lag later (their ages grow by the lag, as the daemon
  decides for ``now + lag``); the fleet's lag is the mean of its vehicles' (one batch);
- the setpoint (position and velocity half a period ahead, acceleration as feed-forward) held
  for the period while the dynamics run at the emulator's 250 Hz, with the airframe's drag;
- the state published is the measured one, with the decided acceleration.

A companion may be frozen for a while (``frozen``, as the chaos flight's SIGSTOP): its
vehicle holds (PX4's offboard-loss Hold, in outline: a position setpoint where it stops
braking at ``accel_max``),
the others see its last published state, older every step (fleetview's classes: older than
three periods it is *missing* and, in a fleet of one formation, every member avoids on its
own that step; older than ``staleness_s`` it has left the formation and is avoided braking to
a stop, not cooperative); thawed, it decides again from its measured state.

Not modelled here: telemetry age and jitter, the bus's own delays beyond ``comm_delay_s``,
wind and sensor noise, companions that die; PX4's own Hold law (its braking; here the
emulator's position loop); and routes (``[[routes]]``): each vehicle flies to its final target.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import msgspec
import numpy as np

from companion.avoidance import Decision, FormationState, Planner, Spheres, fleet_step
from companion.fleetview import SILENT_GROWTH_CAP_S
from companion.reference import ReferenceLaw, TrackingError, TrackingLag
from companion.scenario import Scenario

from .emulator import dynamics
from .emulator.params import SIH_FIT, Params

__all__ = ["AIRFRAMES", "RESPONSE_MODELS", "Airframe", "AirframeRun", "ResponseModel",
           "airframe_of", "fly_airframe", "with_response_model"]

#: The emulator's physics step (sim/emulator: a fixed 250 Hz clock).
PHYSICS_DT_S = 0.004


@dataclass(frozen=True)
class Airframe:
    """A vehicle model for the offline simulator: the emulator's PX4 parameters (``params``:
    overrides of its defaults) and the companion's reference law's bounds."""

    name: str
    params: Mapping[str, float] = field(default_factory=dict)
    #: ``[control] tracking_lag_s``: None measures it, as the companion does by default.
    tracking_lag_s: float | None = None
    reference_reset_m: float = 3.0
    reference_reset_mps: float = 2.5


#: ``fleet-sim offline --airframe``: PX4 SIH's fit, and the crisper airframe the emulator flew
#: before it (drag 0.1/s, tilt lag 0.08 s).
AIRFRAMES: dict[str, Airframe] = {
    "sih-fit": Airframe("sih-fit", SIH_FIT),
    "crisp": Airframe("crisp", {"SIH_KDV": 0.1, "EMU_TILT_TAU": 0.08}),
}


@dataclass(frozen=True)
class ResponseModel:
    """What the selection knows of an airframe's response (``[limits]``): the acceleration it
    tracks (``accel_tracked``, per axis; None: ``accel_max``), how far it misses its
    reference (``tracking_margin_m``, added to every radius) and how long it needs to get out
    of a formation neighbour's way (``d_th_lead_s``: the neighbours' range grows with their
    relative speed)."""

    accel_tracked_mps2: float | None
    tracking_margin_m: float
    d_th_lead_s: float = 0.0


#: Identified per airframe with benchmarks/airframe_margins.py (its output:
#: airframe_margins.out.txt): on PX4 SIH's fit, with 3 m/s^2 some crossings collided, and
#: neither a smaller box alone (obstacles then hit: less authority to dodge) nor a larger
#: radius alone (the crossings' reciprocal swerves) held every crossing at every delay; both
#: together did. The lead (2 s: the 0.3-0.4 s lag and about 1.4 s to move a 2.5 m radius
#: aside at 2.5 m/s^2) held the chaos flight's late member apart offline (2.47 m at worst in
#: benchmarks/airframe_margins.py's chaos rows; 1 s: 2.31 m, 3 s: 0.87 m) and live.
RESPONSE_MODELS: dict[str, ResponseModel] = {"crisp": ResponseModel(None, 0.0),
                                             "sih-fit": ResponseModel(2.5, 0.5, 2.0)}


#: The parameters that make an airframe's response (the rest are PX4's controller's).
RESPONSE_PARAMS = ("SIH_KDV", "SIH_MASS", "SIH_T_TAU", "EMU_TILT_TAU")


def airframe_of(params: Mapping[str, float]) -> Airframe | None:
    """The airframe of :data:`AIRFRAMES` an emulator with these parameter overrides flies (its
    response parameters as that airframe's), None if none."""
    flown = Params(params)
    for airframe in AIRFRAMES.values():
        named = Params(airframe.params)
        if all(flown[p] == named[p] for p in RESPONSE_PARAMS):
            return airframe
    return None


def with_response_model(scenario: Scenario, airframe: Airframe) -> Scenario:
    """``scenario`` with the selection's model of ``airframe``'s response, unless the scenario
    sets its own (``accel_tracked``, ``tracking_margin_m`` or ``d_th_lead_s``)."""
    model = RESPONSE_MODELS.get(airframe.name)
    own = (scenario.limits.accel_tracked is not None or scenario.limits.tracking_margin_m > 0.0
           or scenario.limits.d_th_lead_s > 0.0)
    if model is None or own:
        return scenario
    tracked = None if model.accel_tracked_mps2 is None else (model.accel_tracked_mps2,) * 3
    limits = msgspec.structs.replace(scenario.limits, accel_tracked=tracked,
                                     tracking_margin_m=model.tracking_margin_m,
                                     d_th_lead_s=model.d_th_lead_s)
    return msgspec.structs.replace(scenario, limits=limits)


def _rows_with_silent(decided: list[Decision], deciding: list[int], m: int) -> list[Decision]:
    """Every vehicle's row: the decided ones in place, a frozen companion's a hold (zero)."""
    hold = Decision(np.zeros(3), False, 0)
    out = [hold] * m
    for d, i in zip(decided, deciding):
        out[i] = d
    return out


@dataclass(frozen=True)
class AirframeRun:
    pos: np.ndarray
    vel: np.ndarray
    decisions: list[list[Decision]]
    decide_s: float
    #: Each vehicle's tracking lag at the end (s) and largest tracking error (m) of the flight.
    lag_s: np.ndarray
    tracking_error_m: np.ndarray


def fly_airframe(scenario: Scenario, planner: Planner, airframe: Airframe,
                 progress: Callable[[int, int], None] | None = None,
                 frozen: Mapping[int, tuple[float, float]] | None = None,
                 staleness_s: float = 1.5) -> AirframeRun:
    """Fly ``scenario`` on ``airframe``; positions and velocities on the step grid.

    ``frozen``: vehicle index -> (from, to) scenario seconds its companion is frozen;
    ``staleness_s``: the companions' ``[control] staleness_s`` (a member silent this long
    leaves the formation)."""
    import time

    info = scenario.scenario
    dt = info.dt_s
    steps = int(round(info.duration_s / dt))
    delay_steps = int(round(info.comm_delay_s / dt))
    m = len(scenario.vehicles)
    labels = scenario.formation_labels()
    target = np.array([v.target for v in scenario.vehicles], dtype=float).reshape(m, 3)
    times = np.arange(steps + 1) * dt
    limits = dynamics.Limits.from_params(Params(airframe.params))
    substeps = max(1, int(round(dt / PHYSICS_DT_S)))
    h_s = dt / substeps
    law = ReferenceLaw(dt, scenario.limits.v_max, airframe.reference_reset_m,
                       airframe.reference_reset_mps)
    lags = [TrackingLag(airframe.tracking_lag_s, dt) for _ in range(m)]
    errors = [TrackingError(dt) for _ in range(m)]
    worst = np.zeros(m)
    bodies = [dynamics.Body(list(map(float, v.start)), list(map(float, v.velocity)),
                            on_ground=False, ground_d_m=1e9) for v in scenario.vehicles]
    controllers = [dynamics.Controller() for _ in range(m)]
    refs: list[tuple[np.ndarray, np.ndarray] | None] = [None] * m
    pos = np.zeros((steps + 1, m, 3))
    vel = np.zeros((steps + 1, m, 3))
    accel = np.zeros((steps + 1, m, 3))
    pos[0] = [b.pos_ned_m for b in bodies]
    vel[0] = [b.vel_ned_mps for b in bodies]
    decisions: list[list[Decision]] = []
    decide_s = 0.0
    #: Step each frozen companion froze at, and the vehicle's hold point.
    freeze_steps = {i: (int(round(a / dt)), int(round(b / dt))) for i, (a, b) in
                    (frozen or {}).items()}
    hold_at: dict[int, np.ndarray] = {}
    lone = int(labels.max()) + 1 if m else 0  # labels of no formation, for stale members
    for k in range(steps):
        if progress is not None:
            progress(k, steps)
        asleep = {i for i, (a, b) in freeze_steps.items() if a <= k < b}
        lag = np.array([t.lag_s for t in lags])
        plan_pos, plan_vel = np.empty((m, 3)), np.empty((m, 3))
        for i in range(m):
            if i in asleep:
                plan_pos[i], plan_vel[i] = pos[k, i], vel[k, i]
                continue
            plan_pos[i], plan_vel[i], _ = law.planned_state(refs[i], pos[k, i], vel[k, i],
                                                            float(lag[i]))
            lags[i].observe(plan_pos[i] - pos[k, i], vel[k, i])
            errors[i].observe(times[k], pos[k, i], plan_pos[i], plan_vel[i], float(lag[i]))
            worst[i] = max(worst[i], errors[i].error_m)
        seen = max(k - delay_steps, 0)
        look_s = (k - seen) * dt + float(lag.mean())
        seen_now = scenario.obstacles_at(times[seen])
        delayed = Spheres(seen_now.centre_ned_m, seen_now.velocity_ned_mps, seen_now.radius_m,
                          np.full(len(seen_now), look_s))
        snap_pos, snap_vel, snap_acc = pos[seen].copy(), vel[seen].copy(), accel[seen].copy()
        ages, step_labels = np.full(m, look_s), labels.copy()
        silent: list[int] = []
        for i, (a, b) in freeze_steps.items():
            last = max(a - 1, 0)  # the last state its companion published
            if last < seen < b + delay_steps:
                snap_pos[i], snap_vel[i], snap_acc[i] = pos[last, i], vel[last, i], accel[last, i]
                ages[i] = look_s + (seen - last) * dt
                if ages[i] > staleness_s:
                    step_labels[i] = lone + i  # out of the formation
                    if i in asleep:
                        silent.append(i)
        # fleetview's member classes: older than 3 periods (and not yet stale) is *missing*,
        # and this step every member of its formation avoids on its own
        missing = [i for i in freeze_steps if 3.0 * dt < ages[i] <= staleness_s]
        strategy = info.strategy
        if missing:
            strategy = "independent" if len(set(labels.tolist())) == 1 else strategy
        deciding = [i for i in range(m) if i not in silent]
        if silent:  # as fleetview.FleetView.neighbours: braking to a stop, not cooperative
            brake = np.asarray(scenario.limits.accel_max, dtype=float)
            stop = snap_pos[silent] + snap_vel[silent] * np.abs(snap_vel[silent]) / (2.0 * brake)
            delayed = Spheres.concat(delayed, Spheres(
                stop, np.zeros((len(silent), 3)), np.full(len(silent), scenario.limits.d_safe_m),
                np.minimum(ages[silent], SILENT_GROWTH_CAP_S)))
        tick = time.perf_counter()
        snapshot = FormationState(snap_pos[deciding], snap_vel[deciding], target[deciding],
                                  ages[deciding], snap_acc[deciding])
        decided = fleet_step(planner, snapshot, plan_pos[deciding], plan_vel[deciding],
                             step_labels[deciding], delayed, strategy)
        decide_s += time.perf_counter() - tick
        row = list(decided) if not silent else _rows_with_silent(decided, deciding, m)
        decisions.append(row)
        for i, d in enumerate(row):
            if i in asleep:
                if i not in hold_at:  # where it stops, braking at accel_max (fleetview's too)
                    brake = np.asarray(scenario.limits.accel_max, dtype=float)
                    hold_at[i] = pos[k, i] + vel[k, i] * np.abs(vel[k, i]) / (2.0 * brake)
                hold = hold_at[i]
                accel[k, i] = 0.0
                refs[i] = None
                sp = dynamics.Setpoint(tuple(map(float, hold)), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            else:
                hold_at.pop(i, None)
                a = np.asarray(d.accel_ned_mps2, dtype=float)
                accel[k, i] = a
                sp_pos, sp_vel, sp_acc = law.setpoint(plan_pos[i], plan_vel[i], a)
                refs[i] = law.advance(plan_pos[i], plan_vel[i], a)
                sp = dynamics.Setpoint(tuple(map(float, sp_pos)), tuple(map(float, sp_vel)),
                                       tuple(map(float, sp_acc)))
            body = bodies[i]
            for _ in range(substeps):
                drag = tuple(-limits.drag_per_s * x for x in body.vel_ned_mps)
                dynamics.step(body, controllers[i], sp, limits, h_s, ext_acc_mps2=drag)
            pos[k + 1, i], vel[k + 1, i] = body.pos_ned_m, body.vel_ned_mps
    if progress is not None:
        progress(steps, steps)
    return AirframeRun(pos, vel, decisions, decide_s, np.array([t.lag_s for t in lags]), worst)

