"""The command-line front end: arguments, scenario starts, a clean SIGTERM exit."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.scenario import ScenarioError
from sim.emulator.cli import build_arg_parser
from sim.emulator.scenario import load_setup, speed_limits
from sim.ports import free_udp_block

pytestmark = pytest.mark.timeout(30)


def test_scenario_places_instance_i_below_the_start_of_vehicle_i(tmp_path: Path) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text('[scenario]\nname = "t"\nduration_s = 1.0\n'
                    '[[vehicles]]\nid = 1\nstart = [5.0, -3.0, -20.0]\ntarget = [9.0, 0.0, -20.0]\n'
                    '[[vehicles]]\nid = 0\nstart = [0.0, 0.0, -20.0]\ntarget = [9.0, 0.0, -20.0]\n')
    assert load_setup(toml).starts_ned_m == [(0.0, 0.0, 0.0), (5.0, -3.0, 0.0)]
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n")
    with pytest.raises(ScenarioError, match="bad.toml"):
        load_setup(bad)


def test_a_scenario_raises_px4s_speed_limits_to_its_v_max_within_their_ranges(
        tmp_path: Path) -> None:
    """The companion's trajectory setpoints go through PX4's velocity limits: a scenario's
    v_max above them is set up as one sets up SITL for it, never lowering a limit."""
    assert speed_limits(2.0) == {"MPC_Z_VEL_MAX_DN": 2.0}  # 12 across and 3 up already allow it
    assert speed_limits(8.0) == {"MPC_Z_VEL_MAX_UP": 8.0, "MPC_Z_VEL_MAX_DN": 4.0}
    assert speed_limits(20.0) == {"MPC_XY_VEL_MAX": 20.0, "MPC_Z_VEL_MAX_UP": 8.0,
                                  "MPC_Z_VEL_MAX_DN": 4.0}
    toml = tmp_path / "s.toml"
    toml.write_text('[scenario]\nname = "t"\nduration_s = 1.0\n[limits]\nv_max = 15.0\n'
                    '[[vehicles]]\nid = 0\nstart = [0.0, 0.0, -20.0]\ntarget = [9.0, 0.0, -20.0]\n')
    assert load_setup(toml).params["MPC_XY_VEL_MAX"] == 15.0


def test_arguments_default_to_px4_sitl_layout() -> None:
    parser = argparse.ArgumentParser()
    build_arg_parser(parser)
    args = parser.parse_args(["--count", "3", "--home", "1.5,2.5,100"])
    assert (args.count, args.api_bind_base, args.api_remote_base, args.gcs_bind_base) == (3, 14580, 14540, 18570)
    assert args.home.lat_deg == 1.5 and args.home.alt_m == 100.0


def test_runs_until_sigterm_and_exits_cleanly() -> None:
    api, remote = free_udp_block(2), free_udp_block(2)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim.emulator", "--count", "2", "--api-bind-base", str(api),
         "--api-remote-base", str(remote), "--no-gcs", "--log-level", "WARNING"],
        stdout=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline() for _ in range(2)]  # type: ignore[union-attr]
        assert f"udpin://0.0.0.0:{remote}" in lines[0] and f"udpin://0.0.0.0:{remote + 1}" in lines[1]
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("flag, message", [
    ("FOO", "--param 'FOO': expected NAME=VALUE with a number"),
    ("NOPE=1", "unknown PX4 parameter 'NOPE'"),
])
def test_a_bad_param_flag_is_refused_with_a_plain_message(capsys, flag: str, message: str) -> None:
    from sim.emulator.cli import main_from_args

    parser = argparse.ArgumentParser()
    build_arg_parser(parser)
    assert main_from_args(parser.parse_args(["--count", "1", "--param", flag])) == 2
    assert capsys.readouterr().err.strip() == f"fleet-sim vehicles: {message}"


def test_vehicle_runs_only_that_instance_with_its_sitl_layout() -> None:
    """One PX4 per host (separate hosts): instance 2 of 4 keeps sysid 3, ports base + 2 and the
    start of vehicle 2; a vehicle outside the fleet, or a fault for one not run here, is refused."""
    from sim.emulator.fleet import Fleet, PortBases

    starts = [(float(i), 0.0, 0.0) for i in range(4)]
    fleet = Fleet(4, PortBases(), starts, only=[2])
    (v,) = fleet.vehicles
    c = v.config
    assert (c.instance, c.sysid, c.api_bind_port, c.api_remote[1], c.start_ned_m) == \
        (2, 3, 14582, 14542, (2.0, 0.0, 0.0))
    assert fleet.vehicle(2) is v and fleet.vehicle(0) is None
    with pytest.raises(ValueError, match="--vehicle must name vehicles 0..3"):
        Fleet(4, PortBases(), starts, only=[4])
    done = subprocess.run([sys.executable, "-m", "sim.emulator", "--count", "4", "--vehicle", "2",
                           "--fault", "1@0:reboot"], capture_output=True, text=True, timeout=20)
    assert done.returncode == 2 and "vehicle 0 is not run here (2)" in done.stderr, done.stderr
