"""The live-vs-offline tolerances (README.md, "Live vs offline"), shared by every test that
judges a live flight of a scenario against the offline simulator."""

from __future__ import annotations

from typing import Any

from companion.scenario import Scenario
from sim.metrics import summarize
from sim.offline import run_offline


def assert_like_offline(live: dict[str, Any], scenario: Scenario) -> None:
    """Measured live vs offline: arrival 0.2-0.5 s later, paths 5-6 % longer (the emulated PX4
    follows setpoints with a lag and against drag, and the live run starts from a hover near,
    not at, the start), clearance within 0.02 m, separation 8.2-9.4 m vs 9.7 m."""
    offline = summarize(run_offline(scenario).track, scenario.name, scenario.limits.d_safe_m,
                        scenario.scenario.arrival_radius_m)
    for vid, off in offline["vehicles"].items():
        assert abs(live["vehicles"][vid]["arrival_time_s"] - off["arrival_time_s"]) < 1.5
        assert abs(live["vehicles"][vid]["path_length_m"] - off["path_length_m"]) < 0.08 * off["path_length_m"]
    assert abs(live["min_obstacle_clearance_m"] - offline["min_obstacle_clearance_m"]) < 0.5
    assert live["min_separation_m"] > 0.5 * offline["min_separation_m"]
