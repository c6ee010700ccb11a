"""What one emulated vehicle's 250 Hz physics step costs, flying a trajectory setpoint in OFFBOARD.

    .venv/bin/python benchmarks/bench_emulator_step.py [--steps 50000] [--repeat 5]

The vehicle is stepped by hand on a simulated clock (no sockets, no wall time), armed, taken
off, in OFFBOARD with a trajectory setpoint (position, velocity and acceleration, as the
companion streams them) moving it north at 3 m/s. Prints the best of the repeats in us of CPU
time per step (process time, since the machine is shared; Vehicle.step: Commander checks, the
controller, drag, the land detector, plus the setpoint's parse) and what that is at 32
vehicles and 250 Hz, in % of a core.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from sim.emulator.vehicle import Vehicle, VehicleConfig  # noqa: E402

DT_S = 0.004


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    clock = [0.0]
    v = Vehicle(VehicleConfig(0, 0, ("127.0.0.1", 9)), clock=lambda: clock[0])  # type: ignore[arg-type]
    mav = mavlink2.MAVLink(None, 245, 190)
    addr = ("127.0.0.1", 9)

    def cmd(command: int, *p: float) -> None:
        q = list(p) + [0.0] * (7 - len(p))
        v.handle(mav.command_long_encode(1, 1, command, 0, *q), v.api_link, addr)

    def run(n: int) -> None:
        for _ in range(n):
            clock[0] += DT_S
            v.step(DT_S)

    def setpoint() -> None:
        t = clock[0]
        v.handle(mav.set_position_target_local_ned_encode(
            int(t * 1000), 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0, 3.0 * t, 0.0, -5.0, 3.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0), v.api_link, addr)

    nan = float("nan")
    cmd(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan)
    run(2500)
    setpoint()
    cmd(mavlink2.MAV_CMD_DO_SET_MODE, 1, 6)
    assert v.mode.name == "OFFBOARD", v.mode
    best = float("inf")
    for _ in range(args.repeat):
        t0 = time.process_time()
        for _ in range(args.steps // 12):
            setpoint()  # 20 Hz of setpoints at 250 Hz physics: one every 12.5 steps
            run(12)
        best = min(best, (time.process_time() - t0) / (args.steps // 12 * 12))
    # The setpoint's parse is in the loop: count it (it is the vehicle's work too).
    us = best * 1e6
    print(f"{us:.2f} us per step (best of {args.repeat} x {args.steps}); 32 vehicles at 250 Hz: "
          f"{us * 32 * 250 / 1e4:.1f} % of a core; mode {v.mode.name}, n {v.body.pos_ned_m[0]:.0f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
