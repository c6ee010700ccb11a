"""The avoidance's margins on PX4-like airframes, offline (docs/airframe-response.md).

Each crossing the live tests fly (short_keeping: the chaos flight; crossing: separate hosts;
airspace/two_formations and head_on, the two-fleet airspace test's pairs as one scenario) is
flown by ``sim.offline`` at several communication delays, on the point mass, on the
emulator's crisp airframe and on PX4 SIH's fit (SIH_KDV 1, tilt lag 0.3 s), the latter with
the selection's acceleration box limited to ``accel_tracked`` (none: the scenario's
``accel_max``, 3 m/s^2) and its ``radius_margin_m`` (1 m) grown or not. Deterministic: the
same numbers every run. Arguments: only the cases of these labels.

    .venv/bin/python benchmarks/airframe_margins.py > benchmarks/airframe_margins.out.txt
"""

from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path

import msgspec
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.scenario import load_scenario  # noqa: E402
from sim.airframe import AIRFRAMES  # noqa: E402
from sim.metrics import summarize  # noqa: E402
from sim.offline import run_offline  # noqa: E402

SCENARIOS = ("short_keeping", "crossing", str(ROOT / "config/scenarios/airspace/two_formations.toml"),
             str(ROOT / "benchmarks/scenarios/head_on.toml"))
#: The offline delay is whole steps (dt 0.05 s). At 0.2 s the model's crossing collided
#: (docs/airframe-response.md).
DELAYS_S = (0.05, 0.1, 0.15)
#: Seeds of the start jitter (0: the scenario's starts): each vehicle's start moved by up to
#: 0.5 m north and east, so that each crossing is met in slightly other geometries.
JITTERS = (0, 1, 2, 3)
JITTER_M = 0.5
#: (label, airframe (None: point mass), accel_tracked (None: accel_max), radius_margin_m added).
CASES = [("point", None, None, 0.0), ("crisp", "crisp", None, 0.0), ("sih", "sih-fit", None, 0.0),
         ("sih m+0.5", "sih-fit", None, 0.5)] + [
    (f"sih a{a:g}", "sih-fit", a, 0.0) for a in (2.5, 2.0, 1.5)] + [
    (f"sih a{a:g} m+0.5", "sih-fit", a, 0.5) for a in (2.5, 2.0)]
#: The response model the runner and ``fleet-sim offline --airframe sih-fit`` fly
#: (sim.airframe.RESPONSE_MODELS), by its label.
MODEL_CASE = "sih a2.5 m+0.5"
if len(sys.argv) > 1:  # only the cases named
    CASES = [c for c in CASES if c[0] in sys.argv[1:]]


def fly(name: str, delay_s: float, airframe: str | None, accel: float | None,
        margin_m: float, jitter: int = 0) -> dict:
    sc = load_scenario(name)
    if jitter:
        rng = np.random.default_rng(jitter)
        sc = msgspec.structs.replace(sc, vehicles=[
            msgspec.structs.replace(v, start=tuple(np.add(v.start, [*rng.uniform(
                -JITTER_M, JITTER_M, 2), 0.0]).tolist())) for v in sc.vehicles])
    sc = msgspec.structs.replace(sc, scenario=msgspec.structs.replace(sc.scenario,
                                                                      comm_delay_s=delay_s))
    if accel is not None:
        sc = msgspec.structs.replace(sc, limits=msgspec.structs.replace(
            sc.limits, accel_tracked=(accel,) * 3))
    if margin_m:
        sc = msgspec.structs.replace(sc, limits=msgspec.structs.replace(
            sc.limits, radius_margin_m=sc.limits.radius_margin_m + margin_m))
    result = run_offline(sc, airframe=None if airframe is None else AIRFRAMES[airframe])
    s = summarize(result.track, sc.name, sc.limits.d_safe_m, sc.scenario.arrival_radius_m)
    last = [v["arrival_time_s"] for v in s["vehicles"].values()]
    return {"collisions": s["collisions"], "sep": s["min_separation_m"],
            "clr": s["min_obstacle_clearance_m"], "arrived": s["all_arrived"],
            "last_s": max(x if x is not None else float("inf") for x in last)}


def main() -> None:
    wall = time.perf_counter()
    print("case           scenario        delay jitter coll  sep_m  clear_m  arrived  "
          "last_arrival_s")
    rows: list[tuple[str, float, dict]] = []
    for label, airframe, accel, margin in CASES:
        for name, delay, jitter in itertools.product(SCENARIOS, DELAYS_S, JITTERS):
            r = fly(name, delay, airframe, accel, margin, jitter)
            rows.append((label, delay, r))
            clr = "-" if r["clr"] is None else f"{r['clr']:.2f}"
            print(f"{label:14s} {Path(name).stem:15s} {delay:5.2f} {jitter:6d} "
                  f"{r['collisions']:4d} {r['sep']:6.2f} {clr:>8s} {str(r['arrived']):>8s} "
                  f"{r['last_s']:8.1f}", flush=True)
    for title, most_s in (("every delay and jitter", 1.0),):
        print(f"\nworst over the scenarios, {title}: case, flights with a collision, min "
              "separation (m), min clearance (m), all arrived, latest arrival (s)")
        for label, *_ in CASES:
            mine = [r for lab, d, r in rows if lab == label and d <= most_s + 1e-9]
            clear = [r["clr"] for r in mine if r["clr"] is not None]
            print(f"  {label:14s} {sum(r['collisions'] > 0 for r in mine):2d}/{len(mine):2d}  "
                  f"{min(r['sep'] for r in mine):5.2f}  {min(clear, default=float('nan')):5.2f}  "
                  f"{all(r['arrived'] for r in mine)}  {max(r['last_s'] for r in mine):5.1f}")
    print(f"\n{len(rows)} flights in {time.perf_counter() - wall:.0f} s wall")


if __name__ == "__main__":
    main()
