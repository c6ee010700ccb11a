"""The paper's two experiments, reproduced by the offline simulator, and their twins without
avoidance (which must collide, or the scenarios prove nothing)."""

from pathlib import Path

import msgspec
import numpy as np
import pytest

from companion.avoidance import Part
from companion.scenario import Scenario, load_scenario
from sim.metrics import summarize
from sim.offline import OfflineResult, run_offline

SCENARIOS = Path(__file__).parents[2] / "config" / "scenarios"


def flown(name: str, avoidance: bool = True) -> tuple[Scenario, OfflineResult, dict]:
    s = load_scenario(SCENARIOS / f"{name}.toml")
    if not avoidance:
        s = msgspec.structs.replace(s, scenario=msgspec.structs.replace(s.scenario, avoidance=False))
    r = run_offline(s)
    return s, r, summarize(r.track, s.name, s.limits.d_safe_m, s.scenario.arrival_radius_m)


@pytest.fixture(scope="module")
def keeping() -> tuple[Scenario, OfflineResult, dict]:
    return flown("paper_keeping")


@pytest.fixture(scope="module")
def splitting() -> tuple[Scenario, OfflineResult, dict]:
    return flown("paper_splitting")


@pytest.mark.parametrize("name", ["paper_keeping", "paper_splitting"])
def test_without_avoidance_the_scenario_collides(name: str) -> None:
    _, _, summary = flown(name, avoidance=False)
    assert summary["collisions"] > 0
    assert summary["min_obstacle_clearance_m"] < 0


def test_keeping_avoids_both_obstacles_and_arrives(keeping) -> None:
    s, _, summary = keeping
    assert summary["collisions"] == 0
    assert summary["all_arrived"]
    assert summary["min_obstacle_clearance_m"] > 0
    for v in summary["vehicles"].values():
        assert v["min_obstacle_distance_m"]["obstacle1"] > 10.0
        assert v["min_obstacle_distance_m"]["obstacle2"] > 12.0


def test_keeping_keeps_the_shape(keeping) -> None:
    _, r, summary = keeping
    # Common acceleration plus the slot pull: the cross (10 m arms) keeps its shape within a few
    # metres all the way (measured max 2.0 m; 17 m with shape_gain = 0).
    t = r.track
    slots = t.target_ned_m - t.target_ned_m.mean(axis=0)
    rel = t.vehicle_ned_m - t.vehicle_ned_m.mean(axis=1, keepdims=True)
    assert np.linalg.norm(rel - slots, axis=-1).max() < 4.0
    assert summary["min_separation_m"] > 6.0
    flat = [d for row in r.decisions for d in row]
    # Measured 17 %: a member whose fresh state rejects the common choice flies alone that tick.
    assert np.mean([d.formation_broken for d in flat]) < 0.25


def test_splitting_avoids_splits_into_four_parts_and_rejoins(splitting) -> None:
    s, r, summary = splitting
    assert summary["collisions"] == 0 and summary["all_arrived"]
    assert summary["min_separation_m"] > s.limits.d_safe_m
    parts_seen = {d.part for row in r.decisions for d in row} - {Part.NONE}
    assert parts_seen == {Part.I, Part.II, Part.III, Part.IV}
    # Split: at the crossing the members are far apart; rejoined: at the end, the X again.
    veh = r.track.vehicle_ned_m
    spread = np.linalg.norm(veh - veh.mean(axis=1, keepdims=True), axis=-1).max(axis=1)
    assert spread.max() > 2 * spread[0]
    np.testing.assert_allclose(veh[-1], r.track.target_ned_m, atol=s.scenario.arrival_radius_m)
