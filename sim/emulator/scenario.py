"""What the emulator takes from a scenario file: where the vehicles stand, the seed, and the
``[environment]`` (wind, gusts, sensor noise).

The scenario format is :mod:`companion.scenario`'s, read by its one loader. Instance i is the
vehicle with id i, standing on the ground below its start (the start is where it will fly to),
as PX4 SITL instances stand at their spawn points.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from companion.scenario import Environment, load_scenario
from companion.structs import Vec3

from .disturbances import NoiseConfig, WindConfig

__all__ = ["EmulatorSetup", "load_setup", "wind_and_noise"]


@dataclass(frozen=True)
class EmulatorSetup:
    starts_ned_m: list[Vec3]  # instances 0..max(id); unused ids at the origin
    seed: int
    wind: WindConfig | None
    noise: NoiseConfig | None


def wind_and_noise(env: Environment) -> tuple[WindConfig | None, NoiseConfig | None]:
    """The environment as the emulator's configs; None where it is calm or noiseless."""
    wind = None
    if any(env.wind_ned_mps) or env.gust_std_mps > 0:
        wind = WindConfig(mean_ned_mps=tuple(env.wind_ned_mps), gust_std_mps=env.gust_std_mps,  # type: ignore[arg-type]
                          gust_time_constant_s=env.gust_time_constant_s)
    noise = None
    if env.position_noise_std_m > 0 or env.velocity_noise_std_mps > 0:
        noise = NoiseConfig(pos_std_m=env.position_noise_std_m, vel_std_mps=env.velocity_noise_std_mps)
    return wind, noise


def load_setup(path: str | Path) -> EmulatorSetup:
    """Read a scenario file (raises companion.scenario.ScenarioError naming the file and key)."""
    scenario = load_scenario(path)
    vehicles = scenario.vehicles
    starts: list[Vec3] = [(0.0, 0.0, 0.0)] * (max(v.id for v in vehicles) + 1)
    for v in vehicles:
        starts[v.id] = (v.start[0], v.start[1], 0.0)
    wind, noise = wind_and_noise(scenario.environment)
    return EmulatorSetup(starts, scenario.scenario.seed, wind, noise)
