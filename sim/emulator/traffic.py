"""Simulated ADS-B traffic: a scenario's obstacles broadcast as aircraft, heard by every
emulated vehicle's receiver and forwarded by its PX4 as ADSB_VEHICLE (id 246).

PX4 forwards what its receiver (a pingRX) hears on each MAVLink link, under its own system
id; so does this. Each obstacle is an aircraft with an ICAO address (:func:`icao_of`), a
callsign (its id, upper case, 8 characters), an emitter type (UAV by default) and the validity
flags a receiver sets (coordinates, altitude, heading, velocity, callsign; and ``SIMULATED``,
as it is). One broadcast every ``1 / rate_hz``: its position noise (``noise_m``, standard
deviation per axis, the aircraft's own GNSS error) is the same for every receiver, as one
broadcast is one message in the air; each receiver misses it with probability ``drop`` on its
own. Seeded: the same seed gives the same noise and dropouts.

The obstacles move on the scenario clock, from its ``t0`` (wall-clock seconds: mission
control's go, :meth:`Traffic.go`); before it they sit still at their starts, as mission
control's own tracks do.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink2

from companion.scenario import Scenario

from .geo import GeoPoint, LocalProjection

__all__ = ["ICAO_BASE", "Traffic", "TrafficConfig", "icao_of"]

#: The simulated aircraft's ICAO addresses: this plus the obstacle's index.
ICAO_BASE = 0xADB000
FLAGS = (mavlink2.ADSB_FLAGS_VALID_COORDS | mavlink2.ADSB_FLAGS_VALID_ALTITUDE
         | mavlink2.ADSB_FLAGS_VALID_HEADING | mavlink2.ADSB_FLAGS_VALID_VELOCITY
         | mavlink2.ADSB_FLAGS_VALID_CALLSIGN | mavlink2.ADSB_FLAGS_SIMULATED)


@dataclass(frozen=True)
class TrafficConfig:
    rate_hz: float = 1.0
    #: Position noise of each broadcast, standard deviation per axis, m.
    noise_m: float = 0.0
    #: Probability that a receiver misses a broadcast.
    drop: float = 0.0
    #: ADSB_EMITTER_TYPE of every aircraft (14: UAV).
    emitter_type: int = mavlink2.ADSB_EMITTER_TYPE_UAV
    seed: int = 0

    def check(self) -> None:
        """ValueError naming the bad setting."""
        if not (math.isfinite(self.rate_hz) and 0.1 <= self.rate_hz <= 10.0):
            raise ValueError(f"ADS-B rate must be in [0.1, 10] Hz, got {self.rate_hz}")
        if not (math.isfinite(self.noise_m) and 0.0 <= self.noise_m <= 1000.0):
            raise ValueError(f"ADS-B noise must be in [0, 1000] m, got {self.noise_m}")
        if not (math.isfinite(self.drop) and 0.0 <= self.drop < 1.0):
            raise ValueError(f"ADS-B drop must be in [0, 1), got {self.drop}")
        if not 0 <= self.emitter_type <= 19:
            raise ValueError(f"ADS-B emitter type must be in 0..19, got {self.emitter_type}")


def icao_of(index: int) -> int:
    """The ICAO address of obstacle ``index`` of the scenario."""
    return ICAO_BASE + index


class _Link(Protocol):
    is_down: bool

    def send(self, msg: mavlink2.MAVLink_message) -> None: ...


class _Receiver(Protocol):
    links: list


class Traffic:
    """A scenario's obstacles as ADS-B broadcasts; :meth:`service` sends what is due."""

    def __init__(self, scenario: Scenario, home: GeoPoint, config: TrafficConfig = TrafficConfig()
                 ) -> None:
        config.check()
        self.scenario, self.config = scenario, config
        self.home = home
        self._projection = LocalProjection(home)
        self._rng = random.Random(config.seed)
        self.t0_s: float | None = None
        self._next_s: float | None = None
        #: Broadcasts made, and messages sent and dropped (all receivers).
        self.broadcasts = 0
        self.sent = 0
        self.dropped = 0

    def go(self, t0_s: float) -> None:
        """Scenario t = 0 is wall-clock ``t0_s``: the obstacles move from then on."""
        if not math.isfinite(t0_s):
            raise ValueError(f"traffic t0 must be a finite wall-clock time, got {t0_s}")
        self.t0_s = t0_s

    def messages(self, now_s: float) -> list[mavlink2.MAVLink_adsb_vehicle_message]:
        """One broadcast of every obstacle, as of wall-clock ``now_s`` (noise drawn here)."""
        moving = self.t0_s is not None and now_s >= self.t0_s
        t = now_s - self.t0_s if moving else 0.0
        spheres = self.scenario.obstacles_at(t)
        out = []
        sigma = self.config.noise_m
        for k, spec in enumerate(self.scenario.obstacles):
            n, e, d = (float(x) + (self._rng.gauss(0.0, sigma) if sigma else 0.0)
                       for x in spheres.centre_ned_m[k])
            vn, ve, vd = (float(x) for x in spheres.velocity_ned_mps[k]) if moving else (0.0,) * 3
            lat, lon = self._projection.to_global(n, e)
            heading = math.degrees(math.atan2(ve, vn)) % 360.0
            out.append(mavlink2.MAVLink_adsb_vehicle_message(
                icao_of(k), round(lat * 1e7), round(lon * 1e7),
                mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC, round((self.home.alt_m - d) * 1e3),
                min(35999, round(heading * 100)), min(65535, round(math.hypot(vn, ve) * 100)),
                max(-32768, min(32767, round(-vd * 100))), spec.id[:8].upper().encode(),
                self.config.emitter_type, 0, FLAGS, 0))
        return out

    def service(self, now_s: float, receivers: Iterable[_Receiver]) -> None:
        """Broadcast when due: every obstacle to every receiver's links, each dropped with
        probability ``drop`` per receiver."""
        if self._next_s is None:
            self._next_s = now_s
        if now_s < self._next_s or not self.scenario.obstacles:
            return
        self._next_s = max(self._next_s + 1.0 / self.config.rate_hz, now_s)
        self.broadcasts += 1
        messages = self.messages(now_s)
        for receiver in receivers:
            for msg in messages:
                if self.config.drop and self._rng.random() < self.config.drop:
                    self.dropped += 1
                    continue
                for link in receiver.links:
                    if not link.is_down:
                        link.send(msg)
                        self.sent += 1
