"""Measure the closed-loop responses of real PX4 SITL (and the emulator, to compare).

    .venv/bin/python benchmarks/px4_step_response.py [--backend px4-sitl|emulator|both]
        [--px4-sitl DIR] [--repeat 1]

Each run starts a fresh vehicle, takes off to 10 m with MAVSDK and flies, in offboard, the
flights of ``sim.step_response``: a 3 m/s north velocity step, a 1 m/s^2 east acceleration-only
setpoint for 3 s, and a trajectory-setpoint track (set_position_velocity_acceleration_ned). It
prints the PX4 parameters that shape them and one JSON line of results per run, then the median
and spread (max - min) of each number; the PX4 medians and spreads are the reference kept in
tests/conformance/px4_reference.json. PX4 runs as the highest free instance 9..0.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from mavsdk.asyncio import Mavsdk

from sim.step_response import Drone, measure_all

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.conformance.backends import mavsdk_configuration, start_backend  # noqa: E402

SHOWN_PARAMS = ("MPC_ACC_HOR", "MPC_ACC_HOR_MAX", "MPC_JERK_AUTO", "MPC_JERK_MAX", "MPC_ACC_UP_MAX",
                "MPC_ACC_DOWN_MAX", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC",
                "MPC_XY_P", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC", "MPC_Z_P", "MPC_TILTMAX_AIR",
                "MPC_THR_HOVER", "MPC_XY_VEL_MAX", "MC_ROLL_P", "MC_ROLLRATE_P", "SIH_MASS",
                "SIH_KDV", "SIH_KDW", "SIH_T_MAX", "SIH_L_ROLL")


async def one_run(backend: str, sitl_dir: str) -> dict[str, Any]:
    with start_backend(backend, sitl_dir=sitl_dir) as vehicle:
        async with Mavsdk(mavsdk_configuration()) as sdk:
            await sdk.add_any_connection(vehicle.mavsdk_url)
            system = await sdk.first_autopilot(timeout_s=20.0)
            assert system is not None, "MAVSDK found no autopilot"
            drone = Drone(system)
            params: dict[str, float] = {}
            for name in SHOWN_PARAMS:
                try:
                    params[name] = round(await drone.param.get_param_float(name), 4)
                except Exception:
                    try:
                        params[name] = await drone.param.get_param_int(name)
                    except Exception:
                        pass
            t = time.monotonic()
            result = await measure_all(drone)
            result["wall_s"] = round(time.monotonic() - t, 1)
            await drone.action.land()
            return {"backend": backend, "params": params, **result}


def median_of(runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for flight in ("velocity_step", "acceleration_step", "trajectory_track"):
        keys = [k for k in runs[0][flight] if all(k in r[flight] for r in runs)]
        out[flight] = {k: round(statistics.median(r[flight][k] for r in runs), 3) for k in keys}
        out[flight].update({f"{k}_spread": round(max(r[flight][k] for r in runs) - min(r[flight][k] for r in runs), 3)
                            for k in keys})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--backend", choices=("px4-sitl", "emulator", "both"), default="both")
    ap.add_argument("--px4-sitl", default=os.environ.get("PX4_SITL_DIR", "/work/shared/px4-sitl"))
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--reference-from", nargs="+", metavar="OUT_TXT",
                    help="do not fly: write the reference JSON (stdout) from the PX4 runs in these outputs")
    args = ap.parse_args()
    if args.reference_from:
        runs = [r for path in args.reference_from for line in Path(path).read_text().splitlines()
                if line.startswith("{") and (r := json.loads(line)).get("backend") == "px4-sitl"
                and "velocity_step" in r]
        print(json.dumps({"measured_with": "benchmarks/px4_step_response.py --backend px4-sitl --repeat 3",
                          "outputs": args.reference_from, "runs": len(runs), "params": runs[0]["params"],
                          **median_of(runs)}, indent=1))
        return 0
    backends = ("px4-sitl", "emulator") if args.backend == "both" else (args.backend,)
    print("#", time.strftime("%Y-%m-%d %H:%M:%S"), " ".join(sys.argv))
    for backend in backends:
        runs = []
        for _ in range(args.repeat):
            r = asyncio.run(one_run(backend, args.px4_sitl))
            print(json.dumps(r), flush=True)
            runs.append(r)
        print(json.dumps({"backend": backend, "runs": len(runs), "median": median_of(runs)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
