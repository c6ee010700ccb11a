"""Benchmark: what the secured bus costs (mutual TLS + access control) against plain TCP.

Run: .venv/bin/python benchmarks/bench_security.py [--flights N]

1. Bus latency: vehicle-0 and vehicle-1 (clients) behind a router, all on loopback, as a
   flight connects them; vehicle-0 puts a ~150-byte VehicleState, vehicle-1 echoes it back on
   its own key; half the round trip is the one-way latency. 3000 round trips after 200 of warm-up,
   three times alternately, secured (tls/, per-role certificates, the fleet's ACL on every session) and insecure (tcp/).
2. With ``--flights N``: N live flights of config/scenarios/short_keeping.toml each way
   (``fleet-sim run`` vs ``fleet-sim run --insecure``), tick latency median / p99 (own
   telemetry received -> setpoint sent) from the run's live stats.
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import threading
import time
from pathlib import Path

import _header  # benchmarks/_header.py: the run's header and footer
import numpy as np
import zenoh

from companion import pki
from companion.bus import zenoh_config
from companion.scenario import load_scenario
from companion.schema import SCHEMA_VERSION, VehicleState, encode
from companion.security import role_settings
from sim.ports import free_tcp_port
from sim.runner import RunOptions, run_live

ROOT = Path(__file__).resolve().parents[1]
FLEET = "bench"


def bus_latency_ms(directory: Path | None, trips: int = 3000, warmup: int = 200) -> np.ndarray:
    scheme = "tcp" if directory is None else "tls"
    endpoint = f"{scheme}/127.0.0.1:{free_tcp_port()}"

    def open_as(role: str, mode: str, **endpoints: list[str]) -> zenoh.Session:
        return zenoh.open(zenoh_config(role_settings(directory, role, **endpoints), mode, FLEET,
                                          [0, 1]))

    router = open_as("router", "router", listen=[endpoint])
    a = open_as("vehicle-0", "client", connect=[endpoint])
    b = open_as("vehicle-1", "client", connect=[endpoint])
    echo = b.declare_publisher(f"fleet/{FLEET}/vehicles/1/state")
    back = threading.Event()
    echo_sub = b.declare_subscriber(f"fleet/{FLEET}/vehicles/0/state",
                                    lambda s: echo.put(s.payload.to_bytes()))
    a_sub = a.declare_subscriber(f"fleet/{FLEET}/vehicles/1/state", lambda s: back.set())
    ping = a.declare_publisher(f"fleet/{FLEET}/vehicles/0/state")
    payload = encode(VehicleState(SCHEMA_VERSION, 0, time.time(), (1.0, 2.0, -10.0),
                                  (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (100.0, 0.0, -10.0), 0,
                                  "OFFBOARD", True, 0, "flying"))
    rtt: list[float] = []
    try:
        while not back.is_set():  # routes up
            ping.put(payload)
            back.wait(0.05)
        for i in range(warmup + trips):
            back.clear()
            t = time.perf_counter()
            ping.put(payload)
            if not back.wait(1.0):
                continue
            if i >= warmup:
                rtt.append(time.perf_counter() - t)
    finally:
        for entity in (echo_sub, a_sub):
            entity.undeclare()
        for session in (a, b, router):
            session.close()
    return np.array(rtt) * 1e3 / 2.0


def main() -> None:
    logging.basicConfig(level=logging.ERROR)  # not the insecure runs' warnings
    parser = argparse.ArgumentParser()
    parser.add_argument("--flights", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        pki.init_ca(directory, FLEET, days=1.0)
        for role in ("router", "vehicle-0", "vehicle-1"):
            pki.issue(directory, role, days=1.0)
        print("bus one-way latency (half round trip), ms: median  p90  p99  lost")
        for name, d in 3 * (("insecure tcp", None), ("mTLS + ACL  ", directory)):
            ms = bus_latency_ms(d)
            print(f"  {name}  {np.median(ms):.3f}  {np.percentile(ms, 90):.3f}  "
                  f"{np.percentile(ms, 99):.3f}  {3000 - ms.size}", flush=True)
    if args.flights:
        print("live short_keeping, tick latency ms: median  p99  ticks taken  collisions")
        scenario = load_scenario(ROOT / "config" / "scenarios" / "short_keeping.toml")
        for _ in range(args.flights):
            for name, insecure in (("insecure tcp", True), ("mTLS + ACL  ", False)):
                with tempfile.TemporaryDirectory() as out:
                    result = run_live(scenario, Path(out), RunOptions(insecure=insecure))
                live = result["live"]
                print(f"  {name}  {live['latency_ms']['median']}  {live['latency_ms']['p99']}  "
                      f"{live['decisions']}/{live['decisions_expected']}  {result['collisions']}",
                      flush=True)


if __name__ == "__main__":
    run = _header.start()
    code = main()
    run.finish()
    sys.exit(code)
