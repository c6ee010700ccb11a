"""Air drag with optional seeded wind, and optional sensor noise (no I/O).

The air always drags the vehicle linearly towards the air velocity, as PX4's SIH
quadcopter does (drag force SIH_KDV x air-relative velocity on SIH_MASS: 1/s by
default): still air by default, so a velocity setpoint needs a steady tilt and the
velocity integrator to reach its speed, and acceleration setpoints lose to drag.  Wind adds a mean and
an Ornstein-Uhlenbeck gust, which PX4's velocity integrator then fights.  Sensor noise perturbs only what is
reported, never the true state the dynamics integrate.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

__all__ = ["NoiseConfig", "SensorNoise", "Wind", "WindConfig"]

from companion.structs import Vec3


@dataclass(frozen=True)
class WindConfig:
    """mean_ned_mps is where the air moves to (local NED); gusts are per axis, the vertical
    one at 0.3 of the horizontal strength."""

    mean_ned_mps: Vec3 = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0
    gust_time_constant_s: float = 2.0


class Wind:
    def __init__(self, config: WindConfig, seed: int) -> None:
        self._cfg = config
        self._rng = random.Random(seed)
        self._gust = [0.0, 0.0, 0.0]

    @property
    def config(self) -> WindConfig:
        return self._cfg

    def reconfigure(self, config: WindConfig) -> None:
        """New wind from now on; the gust state and the seeded random stream carry on."""
        self._cfg = config

    def acceleration(self, vel_ned_mps: list[float], dt_s: float, drag_per_s: float) -> Vec3:
        """Drag towards the air velocity; drag_per_s is acceleration per m/s of air-relative speed."""
        cfg = self._cfg
        if cfg.gust_std_mps > 0.0:
            a = math.exp(-dt_s / cfg.gust_time_constant_s)
            b = cfg.gust_std_mps * math.sqrt(1.0 - a * a)
            self._gust = [a * g + b * self._rng.gauss(0.0, 1.0) for g in self._gust]
        return (
            drag_per_s * (cfg.mean_ned_mps[0] + self._gust[0] - vel_ned_mps[0]),
            drag_per_s * (cfg.mean_ned_mps[1] + self._gust[1] - vel_ned_mps[1]),
            drag_per_s * (cfg.mean_ned_mps[2] + self._gust[2] * 0.3 - vel_ned_mps[2]),
        )


@dataclass(frozen=True)
class NoiseConfig:
    pos_std_m: float = 0.0
    vel_std_mps: float = 0.0


class SensorNoise:
    def __init__(self, config: NoiseConfig, seed: int) -> None:
        self._cfg = config
        self._rng = random.Random(seed + 7919)

    @property
    def enabled(self) -> bool:
        return self._cfg.pos_std_m > 0.0 or self._cfg.vel_std_mps > 0.0

    def perturb(self, pos_ned_m: list[float], vel_ned_mps: list[float]) -> tuple[list[float], list[float]]:
        g, ps, vs = self._rng.gauss, self._cfg.pos_std_m, self._cfg.vel_std_mps
        return [p + g(0.0, ps) for p in pos_ned_m], [v + g(0.0, vs) for v in vel_ned_mps]
