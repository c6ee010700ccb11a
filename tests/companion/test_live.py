"""End-to-end with real processes: emulator, 5 companions, obstacle publisher, Zenoh on
loopback, flying config/scenarios/short_keeping.toml. Each run takes ~45 s of wall time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from live_tolerances import assert_like_offline

from companion.scenario import load_scenario
from companion.schema import encode
from sim.runner import LiveRun, RunOptions, run_live

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "config" / "scenarios" / "short_keeping.toml"
pytestmark = pytest.mark.timeout(240)


def test_live_flight_is_collision_free_arrives_and_agrees_with_offline(tmp_path):
    scenario = load_scenario(SHORT)
    live = run_live(scenario, tmp_path)
    assert live["collisions"] == 0 and live["all_arrived"], json.dumps(live, indent=1)
    stats = live["live"]
    assert all(code == 0 for code in stats["exit_codes"].values()), stats["exit_codes"]
    assert stats["decisions"] >= 0.95 * stats["decisions_expected"]  # no missed ticks to speak of
    assert stats["basis"]["formation"] >= 0.9 * stats["decisions"]  # the consensus held
    assert_like_offline(live, scenario)
    assert (tmp_path / "summary.json").exists() and (tmp_path / "trajectory.csv").exists()
    # Every line a companion wrote to stderr is a JSON object, MAVSDK's own lines included.
    lines = [line for i in range(len(scenario.vehicles))
             for line in (tmp_path / "logs" / f"companion_{i}.log").read_text().splitlines()]
    assert lines and all(json.loads(line)["event"] for line in lines)
    assert any(json.loads(line)["src"] == "mavsdk" for line in lines)


def test_live_flight_without_avoidance_collides(tmp_path):
    live = run_live(load_scenario(SHORT), tmp_path, RunOptions(avoidance=False))
    assert live["collisions"] >= 1
    assert live["live"]["basis"]["none"] >= 0.95 * live["live"]["decisions"]


def _inject_garbage(run: LiveRun) -> None:
    for key in (run.keys.state(1), run.keys.obstacle("crosser"), run.keys.mission):
        for data in (b"\x00\xff garbage", b"", encode_nan(run)):
            run.session.put(key, data)


def encode_nan(run: LiveRun) -> bytes:
    from companion.schema import SCHEMA_VERSION, ObstacleTrack
    return encode(ObstacleTrack(SCHEMA_VERSION, "crosser", float("nan"), (0.0, 0.0, 0.0),
                                (0.0, 0.0, 0.0), 5.0, "test"))


def test_companion_killed_then_restarted_mid_flight_and_garbage_on_the_bus(tmp_path):
    """Vehicle 4 loses its companion (SIGKILL) at t=3 s: PX4 fails over to Hold (COM_OBL_RC_ACT=5),
    the others avoid it by its last state; restarted at t=4.5 s it rejoins and arrives.

    Holding, it stops near n = 43 m, in the crosser's path (which it reaches at t = 11 s); the
    restarted companion takes about 3 s to fly again, so a later restart races the crosser."""
    killed = 4
    options = RunOptions(
        extra_time_s=8.0, emulator_params={"COM_OBL_RC_ACT": 5}, hear_vehicles=True,
        schedule=[(2.0, _inject_garbage), (3.0, lambda r: r.kill_companion(killed)),
                  (4.5, lambda r: r.start_companion(killed))])
    run = LiveRun(load_scenario(SHORT), tmp_path, options)
    live = run.run()
    assert live["collisions"] == 0 and live["all_arrived"], json.dumps(live, indent=1)
    rejoined = sorted((s for s in run.states if s.id == killed and s.t_meas_s > run.t0_s + 4.5),
                      key=lambda s: s.t_meas_s)
    assert rejoined and rejoined[0].mode != "OFFBOARD", "vehicle did not fail over"
    assert any(s.mode == "OFFBOARD" and s.status == "flying" for s in rejoined)
    outage = [d for d in run.decisions if d.id != killed and run.t0_s + 3.1 < d.t_s < run.t0_s + 4.0]
    assert outage and any(killed in d.missing for d in outage)  # fallback, never no avoidance
    assert run.decisions and all(d.basis != "none" for d in run.decisions)
    assert all(code == 0 for code in live["live"]["exit_codes"].values())
    logs = "".join((tmp_path / "logs" / f"companion_{i}.log").read_text() for i in range(4))
    assert "bad_payload_ignored" in logs


def test_bad_config_is_refused_before_anything_flies(tmp_path):
    bad = tmp_path / "fleet.toml"
    text = (ROOT / "config" / "fleet" / "example.toml").read_text()
    bad.write_text(text.replace("takeoff_alt_m = 5.0", 'takeoff_alt_m = -5.0'))
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--config", str(bad),
                           "--vehicle", "0"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert "$.mission.takeoff_alt_m" in proc.stderr and str(bad) in proc.stderr
    assert "started" not in proc.stderr  # never reached the bus or the vehicle
