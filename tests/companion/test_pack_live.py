"""A packed live flight: short_keeping's 5 vehicles in two companion processes (0-2, 3-4),
each vehicle its own daemon and MAVLink link (~45 s of wall time)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.scenario import load_scenario
from sim.runner import RunOptions, run_live

SHORT = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "short_keeping.toml"
pytestmark = pytest.mark.timeout(240)


def test_a_packed_flight_flies_like_one_process_per_vehicle(tmp_path):
    live = run_live(load_scenario(SHORT), tmp_path, RunOptions(vehicles_per_process=3))
    assert live["collisions"] == 0 and live["all_arrived"], json.dumps(live, indent=1)
    stats = live["live"]
    assert {k: v for k, v in stats["exit_codes"].items() if k.startswith("compan")} == \
        {"companions_0-2": 0, "companions_3-4": 0}
    assert stats["decisions"] >= 0.95 * stats["decisions_expected"]
    assert stats["basis"]["formation"] >= 0.9 * stats["decisions"]
    for name, ids in (("companions_0-2", {0, 1, 2}), ("companions_3-4", {3, 4})):
        lines = [json.loads(line) for line in
                 (tmp_path / "logs" / f"{name}.log").read_text().splitlines()]
        offboard = {line["vehicle"] for line in lines if line["event"] == "offboard_started"}
        stopped = {line["vehicle"] for line in lines if line["event"] == "offboard_stop"}
        assert offboard == stopped == ids  # every daemon of the pack flew and stopped, by its id
