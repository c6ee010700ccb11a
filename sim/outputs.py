"""One place that writes a flight's outputs: ``summary.json`` (:func:`sim.metrics.summarize`),
``trajectory.csv`` and, when matplotlib (the ``plot`` extra) is installed, the figures
(:mod:`sim.figures`). ``fleet-sim offline``, ``run`` and ``report`` all write through
:func:`write_outputs`, so their outputs read the same.
"""

from __future__ import annotations

import csv
import importlib.util
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import Timing, summarize
from .track import Track

__all__ = ["FIGURES_NEED", "TRAJECTORY_COLUMNS", "figures_available", "unflown_summary",
           "write_outputs", "write_trajectory_csv"]

TRAJECTORY_COLUMNS = ("t_s", "kind", "id", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps",
                      "radius_m")


def write_trajectory_csv(track: Track, path: Path) -> None:
    """``trajectory.csv``: one row per object per step (columns in the README).

    The vehicles' rows are formatted all at once (one ``%`` per row, no csv module: their
    fields never need quoting), in the bytes ``csv.writer`` gives; a 1000-vehicle flight has
    a million of them. The obstacles' rows (few, ids that might need quoting) go through
    ``csv.writer``."""
    veh, vel = track.vehicle_ned_m, track.vehicle_vel_ned_mps
    t_count, m = veh.shape[0], veh.shape[1]
    seen = ~np.isnan(veh[:, :, 0])  # (T, M)
    rows = np.concatenate([np.repeat(track.t_s, m)[:, None],
                           np.tile(np.asarray(track.vehicle_ids, dtype=float), t_count)[:, None],
                           veh.reshape(-1, 3), vel.reshape(-1, 3)], axis=1)[seen.reshape(-1)]
    line = "%.3f,vehicle,%d," + ",".join(["%.3f"] * 6) + ",\r\n"
    lines = [line % tuple(r) for r in rows.tolist()]
    ends = np.cumsum(seen.sum(axis=1))
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRAJECTORY_COLUMNS)
        start = 0
        for k, t in enumerate(track.t_s):
            f.write("".join(lines[start:ends[k]]))
            start = int(ends[k])
            for o, oid in enumerate(track.obstacle_ids):
                w.writerow([f"{t:.3f}", "obstacle", oid,
                            *(f"{x:.3f}" for x in track.obstacle_ned_m[k, o]),
                            *(f"{x:.3f}" for x in track.obstacle_vel_ned_mps[k, o]),
                            f"{track.obstacle_radius_m[o]:.3f}"])


#: What to tell the user when the figures are skipped (the flight daemon does not need matplotlib).
FIGURES_NEED = "figures need matplotlib: pip install 'formation-companion[plot]'"


def figures_available() -> bool:
    """Whether matplotlib (the ``plot`` extra) is installed, so the figures can be drawn."""
    return importlib.util.find_spec("matplotlib") is not None


def write_outputs(track: Track, out_dir: Path, scenario: str, d_safe_m: float,
                  arrival_radius_m: float, timing: Timing | None = None,
                  figures: bool = True, faults: Sequence[str] = (),
                  unready: Sequence[int] = ()) -> dict[str, Any]:
    """Write summary.json, trajectory.csv and (with matplotlib, unless ``figures`` is false)
    the figures to ``out_dir``; return the summary (``faults``, ``unready``: see
    :func:`sim.metrics.summarize`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarize(track, scenario, d_safe_m, arrival_radius_m, timing, faults, unready)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_trajectory_csv(track, out_dir / "trajectory.csv")
    if figures and figures_available():
        from .figures import plot_all  # matplotlib is slow to import and optional; only here

        plot_all(track, out_dir, scenario, d_safe_m)
    return summary


def unflown_summary(out_dir: Path, scenario: str, vehicle_ids: Sequence[int],
                    faults: Sequence[str], unready: Sequence[int] = ()) -> dict[str, Any]:
    """``summary.json`` of a flight that never got its go: the same keys, nothing judged,
    nobody arrived, and the reason in ``faults``."""
    summary = {"scenario": scenario, "duration_s": 0.0, "collisions": 0,
               "min_obstacle_clearance_m": None, "min_separation_m": None, "all_arrived": False,
               "vehicles": {str(v): {"arrived": False, "arrival_time_s": None,
                                     "path_length_m": 0.0, "min_obstacle_distance_m": {},
                                     "min_neighbour_distance_m": None, "gaps_s": []}
                            for v in vehicle_ids},
               "timing": None, "faults": list(faults), "unready": list(unready)}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
