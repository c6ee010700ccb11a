"""The avoidance's margins on PX4-like airframes, offline (docs/airframe-response.md).

Each crossing the live tests fly (short_keeping: the chaos flight; crossing: separate hosts;
airspace/two_formations and head_on, the two-fleet airspace test's pairs as one scenario) is
flown by ``sim.offline`` at several communication delays, on the point mass, on the
emulator's crisp airframe and on PX4 SIH's fit (SIH_KDV 1, tilt lag 0.3 s), the latter with
the selection's acceleration box limited to ``accel_tracked`` (none: the scenario's
``accel_max``, 3 m/s^2) and its ``radius_margin_m`` (1 m) grown or not. Deterministic: the
same numbers every run. Arguments: only the cases of these labels; ``chaos``: the chaos
flight's frozen companion instead (below).

The chaos rows fly ``short_keeping`` as the live chaos flight does up to its faults: companion
1 frozen from 2 to 5 s (``sim.airframe.fly_airframe``'s ``frozen``: its vehicle holds, the
others see its last state ageing, then avoid it braking to a stop), for 35 s, on the SIH fit
without the model, with the model, and with the model and the neighbours' range grown with
their relative speed (``d_th_lead_s`` 2 s, the model the runner now writes). Each row gives the
pair 0-1's least separation in two windows: right after the thaw (t < 10 s) and at the targets
(t >= 10 s: where the live flight collided, vehicle 1 coming last at 6.8 m/s).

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
#: (label, airframe (None: point mass), accel_tracked (None: accel_max), radius_margin_m added,
#: d_th_lead_s).
CASES = [("point", None, None, 0.0, 0.0), ("crisp", "crisp", None, 0.0, 0.0),
         ("sih", "sih-fit", None, 0.0, 0.0), ("sih m+0.5", "sih-fit", None, 0.5, 0.0)] + [
    (f"sih a{a:g}", "sih-fit", a, 0.0, 0.0) for a in (2.5, 2.0, 1.5)] + [
    (f"sih a{a:g} m+0.5", "sih-fit", a, 0.5, 0.0) for a in (2.5, 2.0)] + [
    ("sih a2.5 m+0.5 L2", "sih-fit", 2.5, 0.5, 2.0)]
#: The response model the runner and ``fleet-sim offline --airframe sih-fit`` fly
#: (sim.airframe.RESPONSE_MODELS), by its label.
MODEL_CASE = "sih a2.5 m+0.5 L2"
#: The chaos rows' cases, by label, and the live chaos flight's freeze (vehicle: from, to s).
CHAOS_CASES = ("sih", "sih a2.5 m+0.5", "sih a2.5 m+0.5 L2")
CHAOS_FROZEN = {1: (2.0, 5.0)}
CHAOS = sys.argv[1:] == ["chaos"]
if len(sys.argv) > 1 and not CHAOS:  # only the cases named
    CASES = [c for c in CASES if c[0] in sys.argv[1:]]


def fly(name: str, delay_s: float, airframe: str | None, accel: float | None,
        margin_m: float, jitter: int = 0, lead_s: float = 0.0, chaos: bool = False) -> dict:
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
    if lead_s:
        sc = msgspec.structs.replace(sc, limits=msgspec.structs.replace(sc.limits,
                                                                        d_th_lead_s=lead_s))
    if chaos:
        sc = msgspec.structs.replace(sc, scenario=msgspec.structs.replace(sc.scenario,
                                                                          duration_s=35.0))
    result = run_offline(sc, airframe=None if airframe is None else AIRFRAMES[airframe],
                         frozen=CHAOS_FROZEN if chaos else None)
    s = summarize(result.track, sc.name, sc.limits.d_safe_m, sc.scenario.arrival_radius_m)
    last = [v["arrival_time_s"] for v in s["vehicles"].values()]
    d01 = np.linalg.norm(result.track.vehicle_ned_m[:, 0] - result.track.vehicle_ned_m[:, 1],
                         axis=1)
    early = result.track.t_s < 10.0
    return {"collisions": s["collisions"], "sep": s["min_separation_m"],
            "clr": s["min_obstacle_clearance_m"], "arrived": s["all_arrived"],
            "last_s": max(x if x is not None else float("inf") for x in last),
            "thaw01": float(d01[early].min()), "late01": float(d01[~early].min())}


def chaos_main() -> None:
    """The chaos flight's frozen companion (module docstring), per case, delay and jitter."""
    wall = time.perf_counter()
    print("case              delay jitter coll  sep_m  clear_m  arrived  last_arrival_s  "
          "sep01_thaw  sep01_targets")
    cases = {c[0]: c for c in CASES}
    rows: list[tuple[str, dict]] = []
    for label in CHAOS_CASES:
        _, airframe, accel, margin, lead = cases[label]
        for delay, jitter in itertools.product(DELAYS_S, JITTERS):
            r = fly("short_keeping", delay, airframe, accel, margin, jitter, lead, chaos=True)
            rows.append((label, r))
            print(f"{label:17s} {delay:5.2f} {jitter:6d} {r['collisions']:4d} {r['sep']:6.2f} "
                  f"{r['clr']:8.2f} {str(r['arrived']):>8s} {r['last_s']:8.1f} "
                  f"{r['thaw01']:11.2f} {r['late01']:14.2f}", flush=True)
    print("\nworst per case: flights with a collision, min separation, min 0-1 after the thaw, "
          "min 0-1 at the targets, min clearance (m), all arrived")
    for label in CHAOS_CASES:
        mine = [r for lab, r in rows if lab == label]
        print(f"  {label:17s} {sum(r['collisions'] > 0 for r in mine):2d}/{len(mine):2d}  "
              f"{min(r['sep'] for r in mine):5.2f}  {min(r['thaw01'] for r in mine):5.2f}  "
              f"{min(r['late01'] for r in mine):5.2f}  {min(r['clr'] for r in mine):5.2f}  "
              f"{all(r['arrived'] for r in mine)}")
    print(f"\n{len(rows)} flights in {time.perf_counter() - wall:.0f} s wall")


def main() -> None:
    wall = time.perf_counter()
    print("case              scenario        delay jitter coll  sep_m  clear_m  arrived  "
          "last_arrival_s")
    rows: list[tuple[str, float, dict]] = []
    for label, airframe, accel, margin, lead in CASES:
        for name, delay, jitter in itertools.product(SCENARIOS, DELAYS_S, JITTERS):
            r = fly(name, delay, airframe, accel, margin, jitter, lead)
            rows.append((label, delay, r))
            clr = "-" if r["clr"] is None else f"{r['clr']:.2f}"
            print(f"{label:17s} {Path(name).stem:15s} {delay:5.2f} {jitter:6d} "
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
    chaos_main() if CHAOS else main()
