"""Issue 22's ADS-B intruder offline: deterministic, seconds a flight, so the causes of the live
collisions can be looked at and a rule's effect counted over many seeds.

The scenario's obstacles are broadcast as a receiver hears them (``--rate-hz``, ``--noise-m``
per axis, ``--drop``; each aircraft at rest at its start for ``--before-s`` before the go, as
in a live flight while the vehicles take off; the broadcasts' phase random per seed), each
report goes through the companion's own :class:`companion.adsb.AdsbTraffic` (checks, filter,
radius), and the planner sees the newest track published by then, aged as a receiver ages it
(extrapolated on its velocity, its radius grown by ``radius_growth_mps`` per second of age),
then ``comm_delay_s`` older, as :func:`sim.offline.run_offline` sees every obstacle. The
vehicles fly the point mass or an airframe (``--airframe``, docs/airframe-response.md). The
clearance is to the *true* obstacle (metres from its surface; below 0 is a collision); the
separation between vehicles is counted apart (below ``d_safe_m`` is a collision).

Not modelled: the owner/backup hand-over between receivers (one receiver here: every report
not dropped is published), the bus's jitter, the live machine's load.

    .venv/bin/python benchmarks/bench_adsb_offline.py [--case intruder] [--airframes crisp,pm]
        [--drops 0,0.3] [--seeds 10] [--time-error-s 0.2]

Output kept in benchmarks/bench_adsb_offline.out.txt.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import _header  # noqa: E402

from companion.adsb import EARTH_RADIUS_M, AdsbSettings, AdsbTraffic, Flags  # noqa: E402
from companion.avoidance import Spheres  # noqa: E402
from companion.scenario import Scenario, load_scenario  # noqa: E402
from companion.schema import ObstacleTrack  # noqa: E402
from sim.airframe import AIRFRAMES, with_response_model  # noqa: E402
from sim.offline import run_offline  # noqa: E402
from sim.runner import ADSB_FILTERED_ERROR, ADSB_TIME_ERROR_S  # noqa: E402

CASES = {"paper": ROOT / "config/scenarios/paper_keeping.toml",
         "intruder": ROOT / "benchmarks/adsb_intruder.toml",
         "intruder_late": ROOT / "benchmarks/adsb_intruder_late.toml"}
ORIGIN = (47.397742, 8.545594, 488.0)
FLAGS = (Flags.VALID_COORDS | Flags.VALID_ALTITUDE | Flags.VALID_HEADING | Flags.VALID_VELOCITY
         | Flags.VALID_CALLSIGN | Flags.SIMULATED)


def _geodetic(north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """The inverse of :func:`companion.adsb.to_fleet_ned` around :data:`ORIGIN`."""
    lat0, lon0, alt0 = ORIGIN
    return (lat0 + math.degrees(north_m / EARTH_RADIUS_M),
            lon0 + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0)))),
            alt0 - down_m)


def broadcast_tracks(scenario: Scenario, settings: AdsbSettings, seed: int, rate_hz: float,
                     noise_m: float, drop: float, before_s: float
                     ) -> list[tuple[float, ObstacleTrack]]:
    """(publication time, track) of every report the receiver's tracker publishes."""
    rng = random.Random(seed)
    traffic = AdsbTraffic(settings, ORIGIN)
    published = []
    t = -before_s + rng.random() / rate_hz
    while t < scenario.scenario.duration_s:
        moving = t >= 0.0
        now = scenario.obstacles_at(max(t, 0.0))
        for k in range(len(now.radius_m)):
            if drop and rng.random() < drop:
                continue
            n, e, d = (float(x) + (rng.gauss(0.0, noise_m) if noise_m else 0.0)
                       for x in now.centre_ned_m[k])
            vn, ve, vd = (float(x) for x in now.velocity_ned_mps[k]) if moving else (0.0,) * 3
            lat, lon, alt = _geodetic(n, e, d)
            fields = {"ICAO_address": 0xADB000 + k, "lat": round(lat * 1e7),
                      "lon": round(lon * 1e7), "altitude_type": 1, "altitude": round(alt * 1e3),
                      "heading": min(35999, round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)),
                      "hor_velocity": round(math.hypot(vn, ve) * 100),
                      "ver_velocity": round(-vd * 100), "callsign": f"OBST{k}",
                      "emitter_type": 14, "tslc": 0, "flags": FLAGS}
            track = traffic.offer(fields, t)
            if track is not None:
                published.append((t, track))
        t += 1.0 / rate_hz
    return published


def fly(scenario: Scenario, airframe: str, tracks: list[tuple[float, ObstacleTrack]]
        ) -> dict[str, object]:
    """One offline flight seeing only ``tracks``; its collisions and clearance to the truth."""
    frame = AIRFRAMES.get(airframe)
    if frame is not None:
        scenario = with_response_model(scenario, frame)
    growth = scenario.params().radius_growth_mps
    cls = type(scenario)
    true_obstacles_at = cls.obstacles_at

    def heard_at(_self: Scenario, t_s: float) -> Spheres:
        newest: dict[str, ObstacleTrack] = {}
        for published_s, track in tracks:
            if published_s > t_s:
                break
            newest[track.id] = track
        if not newest:
            return Spheres.empty()
        rows = list(newest.values())
        age = np.array([t_s - r.t_meas_s for r in rows])
        centre = np.array([r.centre_ned_m for r in rows], dtype=float)
        velocity = np.array([r.velocity_ned_mps for r in rows], dtype=float)
        return Spheres(centre + velocity * age[:, None], velocity,
                       np.array([r.radius_m for r in rows]) + growth * age)

    cls.obstacles_at = heard_at  # type: ignore[method-assign]
    try:
        result = run_offline(scenario, airframe=frame)
    finally:
        cls.obstacles_at = true_obstacles_at  # type: ignore[method-assign]
    track = result.track
    centre, _ = scenario.obstacle_paths(track.t_s)
    radius = np.array([o.radius_m for o in scenario.obstacles])
    clearance = np.linalg.norm(track.vehicle_ned_m[:, :, None, :] - centre[:, None, :, :],
                               axis=-1) - radius  # (T, M, N)
    inside = (clearance < 0.0).any(axis=2)  # (T, M)
    collisions = int(np.sum(inside[1:] & ~inside[:-1]) + np.sum(inside[0]))
    veh = track.vehicle_ned_m
    pair = np.linalg.norm(veh[:, :, None, :] - veh[:, None, :, :], axis=-1)  # (T, M, M)
    pair[:, np.arange(veh.shape[1]), np.arange(veh.shape[1])] = np.inf
    to_target = np.linalg.norm(track.vehicle_ned_m - track.target_ned_m[None], axis=-1)
    arrived = bool((to_target <= scenario.scenario.arrival_radius_m).any(axis=0).all())
    return {"collisions": collisions, "min_obstacle_clearance_m": round(float(clearance.min()), 3),
            "min_separation_m": round(float(pair.min()), 3), "all_arrived": arrived,
            "radius_m": sorted({round(t.radius_m, 2) for _, t in tracks})[-1:]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--case", choices=sorted(CASES), default="intruder")
    parser.add_argument("--airframes", default="pm,crisp,sih-fit",
                        help="pm (the point mass) and/or " + ", ".join(AIRFRAMES))
    parser.add_argument("--drops", default="0,0.3")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--rate-hz", type=float, default=1.0)
    parser.add_argument("--noise-m", type=float, default=5.0)
    parser.add_argument("--before-s", type=float, default=5.0)
    parser.add_argument("--time-error-s", type=float, default=ADSB_TIME_ERROR_S,
                        help="[adsb] time_error_s (default: what the runner writes)")
    args = parser.parse_args()
    run = _header.start()
    scenario = load_scenario(CASES[args.case])
    settings = AdsbSettings(radius_unmanned_m=max(o.radius_m for o in scenario.obstacles),
                            position_error_m=ADSB_FILTERED_ERROR * args.noise_m,
                            time_error_s=args.time_error_s)
    for airframe in args.airframes.split(","):
        for drop in (float(d) for d in args.drops.split(",")):
            flights = []
            for seed in range(args.seeds):
                tracks = broadcast_tracks(scenario, settings, seed, args.rate_hz, args.noise_m,
                                          drop, args.before_s)
                flights.append(fly(scenario, airframe, tracks))
            clearances = [f["min_obstacle_clearance_m"] for f in flights]
            print(json.dumps({
                "case": args.case, "airframe": airframe, "drop": drop, "rate_hz": args.rate_hz,
                "noise_m": args.noise_m, "time_error_s": args.time_error_s,
                "radius_m": flights[0]["radius_m"], "flights": len(flights),
                "with_collisions": sum(f["collisions"] > 0 for f in flights),
                "separation_below_d_safe": sum(float(f["min_separation_m"]) <
                                               scenario.limits.d_safe_m for f in flights),
                "min_separation_m": min(float(f["min_separation_m"]) for f in flights),
                "clearance_m": {"min": min(clearances), "median": float(np.median(clearances))},
                "all_arrived": sum(bool(f["all_arrived"]) for f in flights),
                "per_seed_clearance_m": clearances}), flush=True)
    run.finish()
    return 0


if __name__ == "__main__":
    sys.exit(main())
