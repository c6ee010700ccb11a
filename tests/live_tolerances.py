"""The live-vs-offline tolerances (README.md, "Live vs offline"), shared by every test that
judges a live flight of a scenario against the offline simulator."""

from __future__ import annotations

from typing import Any

from companion.scenario import Scenario
from sim.metrics import summarize
from sim.offline import run_offline


def assert_like_offline(live: dict[str, Any], scenario: Scenario) -> None:
    """Bounds from 8 flights of short_keeping on the emulator flying PX4 SIH's fitted airframe
    (benchmarks/bench_live_vs_offline.out.txt; on its default crisper airframe 0.35-0.5 s and
    2-6 % in the flights measured): arrival 0.45-0.95 s later, paths 3.6-7.4 %
    longer (the vehicle trails its setpoints' reference, and its different state makes the
    avoidance take other, mostly vertical, swerves than offline), clearance 0.99-1.15 m vs
    1.10 m, separation 6.6-9.1 m vs 9.7 m. Setpoints pinned to the measured state (the broken
    law) never arrive, paths 27 % short: these bounds fail it."""
    offline = summarize(run_offline(scenario).track, scenario.name, scenario.limits.d_safe_m,
                        scenario.scenario.arrival_radius_m)
    for vid, off in offline["vehicles"].items():
        assert abs(live["vehicles"][vid]["arrival_time_s"] - off["arrival_time_s"]) < 1.5
        assert abs(live["vehicles"][vid]["path_length_m"] - off["path_length_m"]) < 0.11 * off["path_length_m"]
    assert abs(live["min_obstacle_clearance_m"] - offline["min_obstacle_clearance_m"]) < 0.5
    # Separation: 4.75 m (0.49 x offline's 9.69) in a secured flight on the default airframe,
    # 6.6-9.1 m in the others measured; d_safe is 1 m.
    assert live["min_separation_m"] > 0.4 * offline["min_separation_m"]
