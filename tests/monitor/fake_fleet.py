"""A lightweight fake fleet for the monitor's tests: real schema payloads and liveliness tokens on
a real Zenoh session, no emulator and no avoidance.

Run as a process (``python tests/monitor/fake_fleet.py --fleet F --vehicles 0,1 ...``) so a test
can kill it (its tokens vanish at once) or freeze it (SIGSTOP: its data stops, its tokens stay
until the lease). Vehicles fly north at 5 m/s in a row 10 m apart from the time the process
starts (also the mission go); ``--obstacle`` adds one crossing east to west (through
vehicle 0 at t = 9 s; 1 and 2 never come within its radius); ``--formation NAME`` names the
formation the vehicles fly in (``--east-m`` shifts the row east). Prints ``ready``
once its tokens are declared. SIGTERM/SIGINT: clean exit.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

import zenoh

from companion.bus import Keys, zenoh_config
from companion.config import ZenohSettings
from companion.schema import SCHEMA_VERSION, DecisionMsg, MissionGo, ObstacleTrack, VehicleState, encode

SPEED_MPS = 5.0


def states(vid: int, t0_s: float, now_s: float, feasible: bool, formation: str = "",
           east_m: float = 0.0) -> tuple[VehicleState, DecisionMsg]:
    t = now_s - t0_s
    pos = (SPEED_MPS * t, east_m + 10.0 * vid, -10.0 - vid)
    state = VehicleState(SCHEMA_VERSION, vid, now_s, pos, (SPEED_MPS, 0.0, 0.0), (0.0, 0.0, 0.0),
                         (200.0, east_m + 10.0 * vid, -10.0), vid, "OFFBOARD", True, 0, "flying",
                         formation)
    decision = DecisionMsg(SCHEMA_VERSION, vid, now_s, (0.0, 0.0, 0.0), feasible, 0, vid % 2, 100,
                           False, "formation", (), float("inf"), 0.0012, 0.002)
    return state, decision


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--fleet", required=True)
    parser.add_argument("--mode", default="peer", choices=("peer", "client", "router"))
    parser.add_argument("--listen", action="append", default=[])
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--vehicles", default="", help="comma-separated ids")
    parser.add_argument("--obstacle", action="store_true")
    parser.add_argument("--infeasible", type=int, action="append", default=[])
    parser.add_argument("--rate-hz", type=float, default=20.0)
    parser.add_argument("--lease-s", type=float, default=10.0)
    parser.add_argument("--formation", default="")
    parser.add_argument("--east-m", type=float, default=0.0)
    args = parser.parse_args()

    config = zenoh_config(ZenohSettings(listen=args.listen, connect=args.connect, insecure=True), mode=args.mode)
    config.insert_json5("transport/link/tx/lease", json.dumps(int(args.lease_s * 1000)))
    session = zenoh.open(config)
    keys = Keys(args.fleet)
    ids = [int(x) for x in args.vehicles.split(",") if x]
    tokens = [session.liveliness().declare_token(keys.alive(vid)) for vid in ids]
    running = True

    def stop(*_: object) -> None:
        nonlocal running
        running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print("ready", flush=True)
    t0_s = time.time()
    next_s = t0_s
    tick = 0
    while running:
        now_s = time.time()
        for vid in ids:
            state, decision = states(vid, t0_s, now_s, feasible=vid not in args.infeasible,
                                     formation=args.formation, east_m=args.east_m)
            session.put(keys.state(vid), encode(state))
            session.put(keys.decision(vid), encode(decision))
        if args.obstacle:
            t = now_s - t0_s
            session.put(keys.obstacle("crosser"), encode(ObstacleTrack(
                SCHEMA_VERSION, "crosser", now_s, (45.0, 45.0 - SPEED_MPS * t, -10.0),
                (0.0, -SPEED_MPS, 0.0), 6.0, "fake")))
        if tick % int(args.rate_hz) == 0:
            session.put(keys.mission, encode(MissionGo(SCHEMA_VERSION, t0_s)))
        tick += 1
        next_s += 1.0 / args.rate_hz
        time.sleep(max(0.0, next_s - time.time()))
    for token in tokens:
        token.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
