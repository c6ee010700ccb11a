"""The yardstick: collisions are counted as events, between samples too; keys are a contract."""

import json
from pathlib import Path

import numpy as np

from sim.metrics import summarize
from sim.outputs import write_outputs
from sim.track import Track

KEYS = {"scenario", "duration_s", "collisions", "min_obstacle_clearance_m", "min_separation_m",
        "all_arrived", "vehicles", "timing"}
VEHICLE_KEYS = {"arrived", "arrival_time_s", "path_length_m", "min_obstacle_distance_m",
                "min_neighbour_distance_m"}


def track(vehicle_path: np.ndarray, obstacle_path: np.ndarray, radius: float = 1.0,
          target: np.ndarray | None = None) -> Track:
    t = np.arange(len(vehicle_path), dtype=float)
    veh = vehicle_path.reshape(len(t), -1, 3)
    obs = obstacle_path.reshape(len(t), -1, 3)
    return Track(t, list(range(veh.shape[1])), veh, np.zeros_like(veh),
                 veh[-1] if target is None else target, [f"o{i}" for i in range(obs.shape[1])],
                 obs, np.zeros_like(obs), np.full(obs.shape[1], radius))


def test_a_crossing_between_two_samples_is_caught() -> None:
    # The vehicle jumps from 5 m before to 5 m past an obstacle of radius 1 in one step.
    veh = np.array([[-5.0, 0, 0], [5.0, 0, 0]])
    obs = np.zeros((2, 3))
    s = summarize(track(veh, obs), "x", 1.0, 1.0)
    assert s["collisions"] == 1
    assert s["min_obstacle_clearance_m"] == -1.0


def test_collisions_are_events_not_steps() -> None:
    veh = np.array([[x, 0.0, 0.0] for x in (-3, -0.5, 0, 0.5, 3, 3, 0.2, 3)])
    s = summarize(track(veh, np.zeros((len(veh), 3))), "x", 1.0, 1.0)
    assert s["collisions"] == 2


def test_vehicle_pairs_closer_than_d_safe_collide() -> None:
    veh = np.array([[[0.0, 0, 0], [3.0, 0, 0]], [[0.0, 0, 0], [0.5, 0, 0]], [[0.0, 0, 0], [3.0, 0, 0]]])
    s = summarize(track(veh, np.full((3, 1, 3), 100.0)), "x", 1.0, 1.0)
    assert s["collisions"] == 1 and s["min_separation_m"] == 0.5
    assert s["vehicles"]["1"]["min_neighbour_distance_m"] == 0.5


def test_summary_has_exactly_the_contract_keys(tmp_path: Path) -> None:
    veh = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    s = write_outputs(track(veh, np.full((3, 3), 50.0)), tmp_path, "x", 1.0, 0.5)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == s and set(s) == KEYS and set(s["vehicles"]["0"]) == VEHICLE_KEYS
    assert s["min_separation_m"] is None  # one vehicle
    assert s["vehicles"]["0"]["arrival_time_s"] == 2.0 and s["vehicles"]["0"]["path_length_m"] == 2.0
    for name in ("trajectory.csv", "obstacle_distance.png", "trajectories.png", "separation.png"):
        assert (tmp_path / name).stat().st_size > 0
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0]
    assert header == "t_s,kind,id,n_m,e_m,d_m,vn_mps,ve_mps,vd_mps,radius_m"


def test_timing_is_written_and_figures_can_be_skipped(tmp_path: Path) -> None:
    from sim.metrics import Timing

    veh = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    s = write_outputs(track(veh, np.full((3, 3), 50.0)), tmp_path, "x", 1.0, 0.5,
                      Timing(2, 0.25, 1.5), figures=False)
    assert json.loads((tmp_path / "summary.json").read_text())["timing"] == {
        "steps": 2, "decide_s": 0.25, "wall_s": 1.5}
    assert s["timing"]["steps"] == 2
    assert not (tmp_path / "trajectories.png").exists()
