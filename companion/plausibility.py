"""Kinematic plausibility of what the bus says: a vehicle or obstacle cannot teleport.

Defence in depth behind the bus's access control: should a credential leak (or a companion
misbehave), a state or track that moved further since the last accepted one of the same id
than its speed and acceleration allow is refused, counted and never used as the truth. The
test, per id, against the newest accepted sample ``(t0, p0, v0)``::

    |p - (p0 + v0·dt)| <= SLACK_M + ½·ACCEL_FACTOR·|accel_max|·dt²,   |v| <= SPEED_FACTOR·v_max

with ``dt = t - t0``; and a sample measured more than ``REORDER_S`` before the newest
accepted one is refused too (late beyond any reordering; the consensus no longer uses it).
``SLACK_M`` covers an estimator reset of the real vehicle; a real jump bigger than that is
accepted again within about a second, as the allowance grows with ``dt²``. Obstacles get
the same test with :data:`OBSTACLE_SPEED_MAX_MPS` and :data:`OBSTACLE_ACCEL_MAX_MPS2` (tracks
from ADS-B, source ``adsb``, with :data:`ADSB_SPEED_MAX_MPS` and :data:`ADSB_SLACK_M`: crewed
traffic flies far faster than a drone, and its reported position is only good to metres), and
so do the vehicles of another fleet in a shared airspace (their limits are not in our fleet file;
gating them by ours would refuse a faster fleet, and a refused vehicle is not avoided). Ids are
per fleet: vehicle 0 of two fleets are two vehicles.

Pure bookkeeping (no clock, no I/O): the daemon, the monitor, the recorder and the runner
all refuse the same samples.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .logs import num
from .schema import ObstacleTrack, VehicleState

__all__ = ["ACCEL_FACTOR", "ADSB_SLACK_M", "ADSB_SPEED_MAX_MPS", "OBSTACLE_ACCEL_MAX_MPS2",
           "OBSTACLE_SPEED_MAX_MPS", "Plausibility", "REORDER_S", "SLACK_M", "SPEED_FACTOR"]

SLACK_M = 1.0
#: Real vehicles exceed the planner's limits (tracking error, wind, a loaded companion late
#: with its setpoints): how much. 1.5 refused members of an overloaded 32-vehicle flight that
#: overshot to 9-11 m/s at ``v_max`` 6 (1.9x), who were then avoided where they had last been
#: accepted, not where they were.
SPEED_FACTOR = 2.5
ACCEL_FACTOR = 3.0
REORDER_S = 1.0
#: A tracked obstacle's limits (the fleet file has none for them): a fast intruding drone or a
#: helicopter. A track beyond them is refused, so never avoided: at 40 m/s the 45 m/s intruder
#: of issue 22 flew through all five vehicles of benchmarks/adsb_intruder.toml on mission
#: control's own tracks (every track refused, "speed 45.0 m/s > 40.0").
OBSTACLE_SPEED_MAX_MPS = 100.0
OBSTACLE_ACCEL_MAX_MPS2 = 20.0
#: ADS-B tracks (:mod:`companion.adsb`): up to a jet near Mach 1, and positions a few metres
#: off each report (5 m of noise gives ~15 m between two reports; a refused report of a real
#: aircraft would be one it is not avoided by).
ADSB_SPEED_MAX_MPS = 350.0
ADSB_SLACK_M = 50.0


class _Gate:
    def __init__(self, speed_max_mps: float, accel_max_mps2: float,
                 slack_m: float = SLACK_M) -> None:
        if not (math.isfinite(speed_max_mps) and speed_max_mps > 0
                and math.isfinite(accel_max_mps2) and accel_max_mps2 > 0):
            raise ValueError("plausibility limits must be positive and finite")
        self.speed_max_mps, self.accel_max_mps2 = speed_max_mps, accel_max_mps2
        self.slack_m = slack_m
        self.last: dict[object, tuple[float, tuple[float, ...], tuple[float, ...]]] = {}

    def check(self, ident: object, t_s: float, position: Sequence[float],
              velocity: Sequence[float]) -> str | None:
        """None and remembered when plausible, else why not (and forgotten)."""
        # Plain floats, not numpy: every view gates every state it hears (640 a second at 32
        # vehicles at 20 Hz, per process), and a 3-vector in numpy costs ~10x.
        p, v = tuple(map(float, position)), tuple(map(float, velocity))
        speed = math.hypot(*v)
        if speed > self.speed_max_mps:
            return f"implausible: speed {num(speed, 1)} m/s > {self.speed_max_mps:.1f}"
        last = self.last.get(ident)
        if last is not None:
            t0, p0, v0 = last
            if t_s < t0 - REORDER_S:
                return f"implausible: measured {num(t0 - t_s)} s before the newest accepted"
            dt = t_s - t0
            miss = math.dist(p, [a + b * dt for a, b in zip(p0, v0)])
            allowed = self.slack_m + 0.5 * self.accel_max_mps2 * dt * dt
            if miss > allowed:
                return (f"implausible: {num(miss)} m from where it could be ({num(allowed)} m "
                        f"allowed)")
            if t_s < t0:
                return None  # plausible but older: keep the newest as the reference
        self.last[ident] = (t_s, p, v)
        return None


class Plausibility:
    """A gate for the vehicle states of fleet ``fleet`` (with its limits), one for obstacle
    tracks and one for other fleets' vehicles (with the obstacles' limits)."""

    def __init__(self, v_max_mps: float, accel_max_mps2: Sequence[float], fleet: str = "") -> None:
        self.fleet = fleet
        self.vehicles = _Gate(SPEED_FACTOR * v_max_mps,
                              ACCEL_FACTOR * math.hypot(*accel_max_mps2))
        self.obstacles = _Gate(OBSTACLE_SPEED_MAX_MPS, OBSTACLE_ACCEL_MAX_MPS2)
        self.others = _Gate(OBSTACLE_SPEED_MAX_MPS, OBSTACLE_ACCEL_MAX_MPS2)
        self.adsb = _Gate(ADSB_SPEED_MAX_MPS, OBSTACLE_ACCEL_MAX_MPS2, ADSB_SLACK_M)
        self.refused = 0

    def check(self, payload: VehicleState | ObstacleTrack, fleet: str | None = None) -> str | None:
        """None if ``payload`` (of ``fleet``, default: our own) is plausible (and now the
        reference for its fleet and id), else why not."""
        fleet = self.fleet if fleet is None else fleet
        if isinstance(payload, VehicleState):
            gate = self.vehicles if fleet == self.fleet else self.others
            why = gate.check((fleet, payload.id), payload.t_meas_s, payload.position_ned_m,
                             payload.velocity_ned_mps)
        else:
            gate = self.adsb if payload.source == "adsb" else self.obstacles
            why = gate.check((fleet, payload.id), payload.t_meas_s,
                                       payload.centre_ned_m, payload.velocity_ned_mps)
        self.refused += why is not None
        return why
