"""One place that writes a flight's outputs: ``summary.json`` (:func:`sim.metrics.summarize`),
``trajectory.csv`` and, when matplotlib (the ``plot`` extra) is installed, the figures
(:mod:`sim.figures`). ``fleet-sim offline``, ``run`` and ``report`` all write through
:func:`write_outputs`, so their outputs read the same.
"""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import Timing, summarize
from .track import Track

__all__ = ["FIGURES_NEED", "TRAJECTORY_COLUMNS", "figures_available", "write_outputs",
           "write_trajectory_csv"]

TRAJECTORY_COLUMNS = ("t_s", "kind", "id", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps",
                      "radius_m")


def write_trajectory_csv(track: Track, path: Path) -> None:
    """``trajectory.csv``: one row per object per step (columns in the README)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRAJECTORY_COLUMNS)
        for k, t in enumerate(track.t_s):
            for i, vid in enumerate(track.vehicle_ids):
                if not np.isnan(track.vehicle_ned_m[k, i, 0]):
                    w.writerow([f"{t:.3f}", "vehicle", vid,
                                *(f"{x:.3f}" for x in track.vehicle_ned_m[k, i]),
                                *(f"{x:.3f}" for x in track.vehicle_vel_ned_mps[k, i]), ""])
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
                  figures: bool = True) -> dict[str, Any]:
    """Write summary.json, trajectory.csv and (with matplotlib, unless ``figures`` is false)
    the figures to ``out_dir``; return the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarize(track, scenario, d_safe_m, arrival_radius_m, timing)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_trajectory_csv(track, out_dir / "trajectory.csv")
    if figures and figures_available():
        from .figures import plot_all  # matplotlib is slow to import and optional; only here

        plot_all(track, out_dir, scenario, d_safe_m)
    return summary
