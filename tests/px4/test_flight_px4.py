"""The companion flies real PX4 (SIH) through a crossing obstacle: the regression of issue 26,
where own telemetry was lost at offboard start (PX4 SITL's lockstep clock runs a few per cent
slow) and the vehicle hovered in Hold. One PX4 instance, one companion; ~60 s of wall time."""

from __future__ import annotations

import json
from collections.abc import Callable
from contextlib import AbstractContextManager as ContextManager
from pathlib import Path

import pytest

from companion.scenario import load_scenario
from sim.runner import RunOptions, run_live

ROOT = Path(__file__).resolve().parents[2]
CROSSING = ROOT / "config" / "scenarios" / "px4_crossing.toml"


@pytest.mark.px4
@pytest.mark.timeout(720)  # 300 s, and up to 420 s waiting for the SITL ports (conftest)
def test_one_vehicle_on_real_px4_dodges_a_crosser_and_arrives(
        px4_sitl_dir: Path, tmp_path: Path, sitl_ports: Callable[[], ContextManager[None]]) -> None:
    with sitl_ports():  # PX4 SITL instance 0's ports
        live = run_live(load_scenario(CROSSING), tmp_path, RunOptions(px4_sitl=px4_sitl_dir))
    assert live["collisions"] == 0 and live["all_arrived"], json.dumps(live, indent=1)
    # Measured on PX4 SITL: 1.50 m (the world looked at one tracking lag ahead); 0.92 m when it
    # was not, against 1.10 m offline.
    assert live["min_obstacle_clearance_m"] >= 1.0
    events = [json.loads(line)["event"]
              for line in (tmp_path / "logs" / "companion_0.log").read_text().splitlines()]
    assert "offboard_started" in events
    assert "telemetry_lost" not in events and "offboard_lost" not in events
    assert live["live"]["exit_codes"]["px4_0"] == 0
