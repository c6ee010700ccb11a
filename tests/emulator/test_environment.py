"""Wind, gusts and sensor noise: seeded, switchable from a scenario or the command line, and
pushing a hovering vehicle the way a position controller lets it be pushed."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest

from companion.scenario import Environment, ScenarioError
from sim.emulator.cli import build_arg_parser
from sim.emulator.disturbances import NoiseConfig, WindConfig
from sim.emulator.scenario import load_setup, wind_and_noise

from .conftest import Bench

GUSTY = WindConfig(mean_ned_mps=(0.0, 2.0, 0.0), gust_std_mps=1.5, gust_time_constant_s=1.0)
NOISY = NoiseConfig(pos_std_m=0.2, vel_std_mps=0.1)


def _track(seed: int, seconds: float = 8.0) -> list[tuple[float, ...]]:
    bench = Bench(wind=GUSTY, noise=NOISY, seed=seed)
    bench.hover()
    out: list[tuple[float, ...]] = []
    bench.run(seconds, every=lambda: out.append((*bench.v.body.pos_ned_m, *bench.v.reported_pos_ned_m())))
    return out


def test_same_seed_repeats_exactly_and_other_seeds_differ() -> None:
    a, b, c = _track(7), _track(7), _track(8)
    assert a == b  # bit for bit: true and reported positions at every step
    true_gap = max(math.dist(p[:3], q[:3]) for p, q in zip(a, c))
    reported_gap = max(math.dist(p[3:], q[3:]) for p, q in zip(a, c))
    assert true_gap > 0.05 and reported_gap > 0.3  # gusts move the vehicle, noise moves the report


def test_noise_perturbs_only_the_report() -> None:
    track = _track(3, seconds=4.0)
    errors = [math.dist(t[:3], t[3:]) for t in track]
    mean_sq = sum(e * e for e in errors) / len(errors)
    # 3 axes of 0.2 m standard deviation: E|err|^2 = 3 * 0.04 = 0.12 m^2.
    assert 0.09 < mean_sq < 0.15


def test_steady_wind_pushes_a_hovering_vehicle_then_hold_wins() -> None:
    bench = Bench()
    bench.hover()
    v = bench.v
    start = list(v.body.pos_ned_m)
    v.faults.wind((0.0, 6.0, 0.0))
    east: list[float] = []
    bench.run(25.0, every=lambda: east.append(v.body.pos_ned_m[1] - start[1]))
    peak = max(east)
    # Drag 0.1/s (SIH_KDV / SIH_MASS) on 6 m/s is 0.6 m/s^2 of push; the P/PI loops let it in
    # only briefly.
    assert 0.05 < peak < 1.5
    assert east.index(peak) * Bench.DT_S < 10.0  # pushed early, then recovered
    assert abs(east[-1]) < 0.1 and min(east) > -0.5
    # Holding against the wind takes a steady lean upwind: -0.6 m/s^2 east.
    assert v.controller.acc_sp_mps2[1] == pytest.approx(-0.6, abs=0.05)
    assert abs(v.body.vel_ned_mps[1]) < 0.05


def test_scenario_environment_and_seed_reach_the_emulator(tmp_path: Path) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text('[scenario]\nname = "t"\nduration_s = 1.0\nseed = 42\n'
                    '[environment]\nwind_ned_mps = [1.0, -2.0, 0.0]\ngust_std_mps = 0.5\n'
                    'position_noise_std_m = 0.3\n'
                    '[[vehicles]]\nid = 0\nstart = [0.0, 0.0, -20.0]\ntarget = [9.0, 0.0, -20.0]\n')
    setup = load_setup(toml)
    assert setup.seed == 42
    assert setup.wind == WindConfig(mean_ned_mps=(1.0, -2.0, 0.0), gust_std_mps=0.5, gust_time_constant_s=2.0)
    assert setup.noise == NoiseConfig(pos_std_m=0.3, vel_std_mps=0.0)
    assert wind_and_noise(Environment()) == (None, None)  # calm and exact by default
    bad = tmp_path / "bad.toml"
    bad.write_text(toml.read_text().replace("gust_std_mps = 0.5", "gust_std_mps = -1.0"))
    with pytest.raises(ScenarioError, match=r"\$\.environment"):
        load_setup(bad)


def test_command_line_switches_wind_gusts_noise_and_seed() -> None:
    parser = argparse.ArgumentParser()
    build_arg_parser(parser)
    args = parser.parse_args(["--wind", "3,0,0", "--gusts", "1.2", "--gust-time-constant", "4",
                              "--noise", "0.1,0.05", "--seed", "9"])
    assert (args.wind, args.gusts, args.gust_time_constant, args.noise, args.seed) == (
        [3.0, 0.0, 0.0], 1.2, 4.0, [0.1, 0.05], 9)
    for bad in (["--wind", "3,0"], ["--wind", "nan,0,0"], ["--gusts", "-1"], ["--noise", "0.1"]):
        with pytest.raises(SystemExit):
            parser.parse_args(bad)
