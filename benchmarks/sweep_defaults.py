"""Measure the beyond-the-paper switches on the paper scenarios (how the defaults were chosen).

Run: .venv/bin/python benchmarks/sweep_defaults.py
Prints one row per (scenario, variant): collisions, min clearance, min separation, arrivals,
mean path length, the largest shape error (a member's distance from its slot relative to the
formation's centre), and how many member decisions broke formation or were infeasible
(out of steps x members = 5000).
"""

from __future__ import annotations

import _header  # benchmarks/_header.py: the run's header and footer
import msgspec
import numpy as np

from companion.scenario import load_scenario
from sim.metrics import summarize
from sim.offline import run_offline

#: Changes to [limits]; a "comm_delay_s" entry changes [scenario] instead.
VARIANTS: dict[str, dict[str, object]] = {
    "paper (no switches)": dict(horizon_s=None, radius_margin_m=0.0, radius_growth_mps=0.0,
                                extrapolate=False, target_point="paper", shape_gain=0.0),
    "defaults": {},
    "no margin": dict(radius_margin_m=0.0),
    "margin 2 m": dict(radius_margin_m=2.0),
    "no slot pull": dict(shape_gain=0.0),
    "slot pull 1/s^2": dict(shape_gain=1.0),
    "no extrapolation": dict(extrapolate=False),
    "horizon 10 s": dict(horizon_s=10.0),
    "horizon 5 s": dict(horizon_s=5.0),
    "paper target point": dict(target_point="paper"),
    "delay 0.5 s": dict(comm_delay_s=0.5),
    "delay 0.5 s, no extrap.": dict(comm_delay_s=0.5, extrapolate=False),
    "delay 1 s": dict(comm_delay_s=1.0),
    "delay 1 s, no extrap.": dict(comm_delay_s=1.0, extrapolate=False),
}


def main() -> None:
    print(f"{'scenario':16} {'variant':24} coll clear_m  sep_m arrived path_m shape_m broken infeas")
    for name in ("paper_keeping", "paper_splitting"):
        base = load_scenario(f"config/scenarios/{name}.toml")
        for label, change in VARIANTS.items():
            change = dict(change)
            info = base.scenario
            if "comm_delay_s" in change:
                info = msgspec.structs.replace(info, comm_delay_s=change.pop("comm_delay_s"))
            s = msgspec.structs.replace(base, scenario=info,
                                        limits=msgspec.structs.replace(base.limits, **change))
            r = run_offline(s)
            summ = summarize(r.track, name, s.limits.d_safe_m, s.scenario.arrival_radius_m)
            flat = [d for row in r.decisions for d in row]
            path = np.mean([v["path_length_m"] for v in summ["vehicles"].values()])
            t = r.track
            slots = t.target_ned_m - t.target_ned_m.mean(axis=0)
            rel = t.vehicle_ned_m - t.vehicle_ned_m.mean(axis=1, keepdims=True)
            shape = np.linalg.norm(rel - slots, axis=-1).max()
            arrived = sum(v["arrived"] for v in summ["vehicles"].values())
            print(f"{name:16} {label:24} {summ['collisions']:4d} {summ['min_obstacle_clearance_m']:7.2f}"
                  f" {summ['min_separation_m']:6.2f} {arrived:4d}/{len(summ['vehicles'])} {path:7.1f}"
                  f" {shape:7.1f}"
                  f" {sum(d.formation_broken for d in flat):6d} {sum(not d.feasible for d in flat):6d}",
                  flush=True)


if __name__ == "__main__":
    run = _header.start()
    main()
    run.finish()
