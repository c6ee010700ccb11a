"""What the emulator takes from a scenario file: where the vehicles stand, the seed, the
``[environment]`` (wind, gusts, sensor noise), and PX4's speed limits for its ``v_max``.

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
from .params import Params

__all__ = ["EmulatorSetup", "load_setup", "speed_limits", "wind_and_noise"]

#: PX4's limits on the velocity its position and velocity loops command.
SPEED_LIMIT_PARAMS = ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN")


@dataclass(frozen=True)
class EmulatorSetup:
    starts_ned_m: list[Vec3]  # instances 0..max(id); unused ids at the origin
    seed: int
    wind: WindConfig | None
    noise: NoiseConfig | None
    params: dict[str, float]  # PX4 parameters the scenario needs (``speed_limits``)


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


def speed_limits(v_max_mps: float) -> dict[str, float]:
    """PX4's speed limits raised to ``v_max_mps`` within their ranges (never lowered), as one
    sets up SITL for a fast scenario: the companion's trajectory setpoints go through PX4's
    velocity limits, so at the defaults (12 m/s across, 3 up, 1.5 down) a scenario's 20 m/s
    would be flown at 12. The vertical ranges stop at 8 up and 4 down, as PX4's do."""
    defaults = Params()
    return {name: min(max(defaults[name], v_max_mps), defaults.spec(name).max)
            for name in SPEED_LIMIT_PARAMS if defaults[name] < v_max_mps}


def load_setup(path: str | Path) -> EmulatorSetup:
    """Read a scenario file (raises companion.scenario.ScenarioError naming the file and key)."""
    scenario = load_scenario(path)
    vehicles = scenario.vehicles
    starts: list[Vec3] = [(0.0, 0.0, 0.0)] * (max(v.id for v in vehicles) + 1)
    for v in vehicles:
        starts[v.id] = (v.start[0], v.start[1], 0.0)
    wind, noise = wind_and_noise(scenario.environment)
    return EmulatorSetup(starts, scenario.scenario.seed, wind, noise,
                         speed_limits(scenario.limits.v_max))
