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

import sys
import time
from pathlib import Path

import msgspec

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.scenario import load_scenario  # noqa: E402
from sim.airframe import AIRFRAMES  # noqa: E402
from sim.metrics import summarize  # noqa: E402
from sim.offline import run_offline  # noqa: E402

SCENARIOS = ("short_keeping", "crossing", str(ROOT / "config/scenarios/airspace/two_formations.toml"),
             str(ROOT / "benchmarks/scenarios/head_on.toml"))
DELAYS_S = (0.05, 0.1, 0.15, 0.2)
#: (label, airframe (None: point mass), accel_tracked (None: accel_max), radius_margin_m added).
CASES = [("point", None, None, 0.0), ("crisp", "crisp", None, 0.0), ("sih", "sih-fit", None, 0.0),
         ("sih m+0.5", "sih-fit", None, 0.5)] + [
    (f"sih a{a:g}", "sih-fit", a, 0.0) for a in (2.5, 2.0, 1.5)] + [
    (f"sih a{a:g} m+0.5", "sih-fit", a, 0.5) for a in (2.5, 2.0)]
if len(sys.argv) > 1:  # only the cases named
    CASES = [c for c in CASES if c[0] in sys.argv[1:]]


def fly(name: str, delay_s: float, airframe: str | None, accel: float | None,
        margin_m: float) -> dict:
    sc = load_scenario(name)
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
    print("case         scenario        delay  coll  sep_m  clear_m  arrived  last_arrival_s")
    worst: dict[str, list] = {}
    for label, airframe, accel, margin in CASES:
        for name in SCENARIOS:
            for delay in DELAYS_S:
                r = fly(name, delay, airframe, accel, margin)
                short = Path(name).stem
                clr = "-" if r["clr"] is None else f"{r['clr']:.2f}"
                print(f"{label:12s} {short:15s} {delay:5.2f} {r['collisions']:5d} {r['sep']:6.2f} "
                      f"{clr:>8s} {str(r['arrived']):>8s} {r['last_s']:8.1f}", flush=True)
                w = worst.setdefault(label, [0, float("inf"), float("inf"), True, 0.0])
                w[0] += r["collisions"]
                w[1] = min(w[1], r["sep"])
                w[2] = min(w[2], r["clr"] if r["clr"] is not None else float("inf"))
                w[3] = w[3] and r["arrived"]
                w[4] = max(w[4], r["last_s"])
    print("\nworst over scenarios x delays: case, collisions, min separation (m), min clearance "
          "(m), all arrived, latest arrival (s)")
    for label, (c, sep, clr, arrived, last) in worst.items():
        print(f"  {label:12s} {c:3d}  {sep:5.2f}  {clr:5.2f}  {arrived}  {last:5.1f}")
    print(f"\n{len(CASES) * len(SCENARIOS) * len(DELAYS_S)} flights in "
          f"{time.perf_counter() - wall:.0f} s wall")


if __name__ == "__main__":
    main()
