"""Issue 22's ADS-B targets, flown live with ``--obstacles adsb`` (the fleet knows of the
obstacles only through ADS-B, which every emulated PX4 forwards from its receiver at 1 Hz with
5 m of position noise per axis): the paper scenario and a 45 m/s intruder of radius 15 m
crossing a 5-vehicle formation (benchmarks/adsb_intruder.toml), each with no ADS-B message
dropped and with 30 % dropped (per receiver).

For each flight: collisions, the clearance to the obstacles (metres beyond d_safe), the
vehicles' separation, the obstacle tracks on the bus as recorded (per key: how many, how many
measurement times, how many published twice by two vehicles, the gaps between measurement
times: one track per broadcast, not one per receiver), and the bad payloads mission control's
recorder counted (vehicle states as well as tracks).

    .venv/bin/python benchmarks/bench_adsb.py [--only paper|intruder] [--drops 0,0.3] [--repeat N]

Output kept in benchmarks/bench_adsb.out.txt. Each flight ~1-1.5 min on this 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import _header  # noqa: E402

from companion.monitor.record import read_recording  # noqa: E402
from companion.scenario import load_scenario  # noqa: E402
from companion.schema import ObstacleTrack  # noqa: E402
from sim.runner import RunOptions, run_live  # noqa: E402

CASES = {"paper": ROOT / "config/scenarios/paper_keeping.toml",
         "intruder": ROOT / "benchmarks/adsb_intruder.toml",
         "intruder_late": ROOT / "benchmarks/adsb_intruder_late.toml"}


def fly(name: str, drop: float, rate_hz: float, noise_m: float, out: Path) -> dict[str, object]:
    scenario = load_scenario(CASES[name])
    start = time.time()
    summary = run_live(scenario, out, RunOptions(obstacles="adsb", adsb_rate_hz=rate_hz,
                                                 adsb_noise_m=noise_m, adsb_drop=drop))
    wall_s = time.time() - start
    tracks: dict[str, list[ObstacleTrack]] = {}
    for m in read_recording(out / "flight.mcap").messages:
        if isinstance(m.record, ObstacleTrack):
            tracks.setdefault(m.topic, []).append(m.record)
    per_key = {}
    for key, got in tracks.items():
        t = np.array(sorted(x.t_meas_s for x in got))
        distinct = np.unique(t)
        gaps = np.diff(distinct) if len(distinct) > 1 else np.array([np.nan])
        per_key[key.rsplit("/", 1)[1]] = {
            "tracks": len(got), "measurement_times": len(set(t)),
            # the same broadcast published by two vehicles (a hand-over): one in every view
            "published_twice": len(got) - len(set(t)),
            "sources": sorted({x.source for x in got}),
            "radius_m": sorted({x.radius_m for x in got}),
            "gap_s": {"min": round(float(np.nanmin(gaps)), 3),
                      "median": round(float(np.nanmedian(gaps)), 3),
                      "max": round(float(np.nanmax(gaps)), 3)}}
    live = summary["live"]
    return {"case": name, "drop": drop, "rate_hz": rate_hz, "noise_m": noise_m,
            "collisions": summary["collisions"],
            "min_obstacle_clearance_m": round(summary["min_obstacle_clearance_m"], 3),
            "min_separation_m": round(summary["min_separation_m"], 3),
            "all_arrived": summary["all_arrived"], "obstacles_on_bus": per_key,
            "bad_payloads": live.get("bad_payloads"), "faults": live.get("faults"),
            "wall_s": round(wall_s, 1), "load_1min": round(os.getloadavg()[0], 1)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--only", choices=sorted(CASES))
    parser.add_argument("--drops", default="0,0.3")
    parser.add_argument("--rate-hz", type=float, default=1.0)
    parser.add_argument("--noise-m", type=float, default=5.0)
    parser.add_argument("--repeat", type=int, default=1, help="flights of each case and drop")
    parser.add_argument("--keep", type=Path, help="keep each flight's folder under this")
    args = parser.parse_args()
    run = _header.start()
    for name in [args.only] if args.only else list(CASES):
        for drop, k in ((float(d), k) for d in args.drops.split(",") for k in range(args.repeat)):
            with tempfile.TemporaryDirectory(prefix="bench-adsb-") as tmp:
                out = (args.keep / f"{name}-{drop:g}-{k}") if args.keep else Path(tmp)
                try:
                    result = fly(name, drop, args.rate_hz, args.noise_m, out)
                except Exception as exc:  # noqa: BLE001  one flight's failure, said; go on
                    result = {"case": name, "drop": drop, "failed": f"{type(exc).__name__}: {exc}"}
                print(json.dumps(result), flush=True)
    run.finish()
    return 0


if __name__ == "__main__":
    sys.exit(main())
