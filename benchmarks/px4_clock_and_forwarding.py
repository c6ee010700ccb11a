"""What PX4 sends for the companion's clock check, and what it forwards to its GCS port, on
real PX4 SITL and on the emulator side by side (docs/clocks-and-gcs.md cites the output,
benchmarks/px4_clock_and_forwarding.out.txt).

    .venv/bin/python benchmarks/px4_clock_and_forwarding.py [--backend px4|emulator|both]

For each backend:
1. the onboard link for 10 s (pymavlink where MAVSDK would listen): SYSTEM_TIME and TIMESYNC
   rates, SYSTEM_TIME's ``time_unix_usec`` against the host clock at receipt, and our own
   TIMESYNC requests' replies (ts1 echoed, round trip);
2. a second component (pymavlink, the vehicle's system id, component 191) sending STATUSTEXT,
   COLLISION and TIMESYNC to the onboard port from its own UDP port: what reaches the GCS port,
   with which ids;
3. MAVSDK on the onboard link sending STATUSTEXT and COLLISION through ``mavlink_direct``:
   what reaches the GCS port, with which ids, and MAVSDK's own HEARTBEAT.
The GCS side binds PX4's GCS port 14550 (PX4 SITL sends there); the emulator's is its own.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink import mavutil  # noqa: E402

N_SENT = 10


def onboard(url: str, sysid: int, seconds: float = 10.0) -> dict:
    conn = mavutil.mavlink_connection(url, source_system=245, source_component=190, dialect="common")
    counts: collections.Counter = collections.Counter()
    offsets, rtts, echoed = [], [], 0
    pending: dict[int, float] = {}
    t0 = time.monotonic()
    next_req = t0
    try:
        while (now := time.monotonic()) - t0 < seconds:
            if now >= next_req and conn.target_system:  # once PX4's link knows us
                next_req = now + 1.0
                ts1 = time.monotonic_ns()
                pending[ts1] = now
                conn.mav.timesync_send(0, ts1)
            m = conn.recv_match(blocking=True, timeout=0.05)
            if m is None or m.get_srcSystem() != sysid:
                continue
            if not conn.target_system:
                conn.target_system = sysid
                conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            t = m.get_type()
            if t == "SYSTEM_TIME":
                counts[t] += 1
                offsets.append(time.time() - m.time_unix_usec / 1e6)
            elif t == "TIMESYNC" and m.tc1 == 0:
                counts["TIMESYNC requests"] += 1
            elif t == "TIMESYNC" and m.ts1 in pending:
                echoed += 1
                rtts.append(time.monotonic() - pending.pop(m.ts1))
    finally:
        conn.close()
    return {"SYSTEM_TIME_hz": round(counts["SYSTEM_TIME"] / seconds, 2),
            "TIMESYNC_request_hz": round(counts["TIMESYNC requests"] / seconds, 2),
            "receipt_minus_gps_ms": {"min": round(min(offsets) * 1e3, 2),
                                     "median": round(statistics.median(offsets) * 1e3, 2),
                                     "max": round(max(offsets) * 1e3, 2)} if offsets else None,
            "timesync_replies_echoed": echoed,
            "timesync_rtt_ms_min": round(min(rtts) * 1e3, 2) if rtts else None}


def gcs_counts(gcs, seconds: float, own_sysid: int) -> collections.Counter:
    got: collections.Counter = collections.Counter()
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        g = gcs.recv_match(blocking=True, timeout=0.05)
        if g is None:
            continue
        t = g.get_type()
        if t in ("STATUSTEXT", "COLLISION", "TIMESYNC", "PING", "HEARTBEAT") \
                and g.get_srcComponent() != 1 and g.get_srcSystem() in (own_sysid, 245):
            got[f"{t} from {g.get_srcSystem()}/{g.get_srcComponent()}"] += 1
    return got


def _hello(gcs) -> None:
    """Our heartbeat until the vehicle's GCS link answers (then it sends to us)."""
    for _ in range(10):
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        if gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) is not None:
            return


def second_component(onboard_port: int, gcs, sysid: int) -> dict:
    comp = mavutil.mavlink_connection(f"udpout:127.0.0.1:{onboard_port}", source_system=sysid,
                                      source_component=191, dialect="common")
    try:
        _hello(gcs)
        for k in range(N_SENT):
            comp.mav.statustext_send(4, f"probe {k}: avoiding".encode())
            comp.mav.collision_send(1, 3, 3, 2, 2.0, 0.5, 1.0)
            comp.mav.timesync_send(0, 1000 + k)
            time.sleep(0.1)
        return dict(gcs_counts(gcs, 1.5, sysid))
    finally:
        comp.close()


async def via_mavsdk(mavsdk_url: str, gcs, sysid: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
    from mavsdk.plugins.mavlink_direct import MavlinkMessage

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.add_any_connection(mavsdk_url)
    system = await sdk.first_autopilot(timeout_s=20)
    direct = MavlinkDirectAsync(system)
    try:
        await asyncio.to_thread(_hello, gcs)
        for k in range(N_SENT):
            await direct.send_message(MavlinkMessage("STATUSTEXT", 0, 0, 0, 0, json.dumps(
                {"severity": 4, "text": f"mavsdk {k}", "id": 0, "chunk_seq": 0})))
            await direct.send_message(MavlinkMessage("COLLISION", 0, 0, 0, 0, json.dumps(
                {"src": 1, "id": 3, "action": 3, "threat_level": 2, "time_to_minimum_delta": 2.0,
                 "altitude_minimum_delta": 0.5, "horizontal_minimum_delta": 1.0})))
            await asyncio.sleep(0.1)
        return dict(await asyncio.to_thread(gcs_counts, gcs, 1.5, sysid))
    finally:
        sdk.destroy()


def run(backend: str) -> dict:
    if backend == "px4":
        from sim.px4sitl import Px4Instance, find_px4_sitl, free_instances

        instance = free_instances(1)[0]
        with tempfile.TemporaryDirectory() as work:
            with Px4Instance(find_px4_sitl(os.environ.get("PX4_SITL_DIR", "/work/shared/px4-sitl")),
                             instance, Path(work)) as px4:
                time.sleep(3.0)
                ports = (px4.pymavlink_url, 14580 + instance, f"udpout:127.0.0.1:{18570 + instance}",
                         px4.mavsdk_url, px4.system_id)
                return measure(*ports)
    from sim.testkit import EmulatedFleet

    with EmulatedFleet(count=1) as fleet:
        v = fleet[0]
        return measure(f"udpin:127.0.0.1:{v.mavlink_port}", _emulator_api_bind(v),
                       f"udpin:127.0.0.1:{v.gcs_port}", v.mavsdk_url, v.sysid)


def _emulator_api_bind(v) -> int:
    """The emulator's onboard (API) bind port: where its datagrams come from."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", v.mavlink_port))
        sock.settimeout(5.0)
        return int(sock.recvfrom(4096)[1][1])


def measure(onboard_url: str, onboard_port: int, gcs_url: str, mavsdk_url: str, sysid: int) -> dict:
    result = {"onboard link (10 s)": onboard(onboard_url, sysid)}
    # One GCS socket throughout: PX4's GCS link keeps sending to the first address it heard.
    gcs = mavutil.mavlink_connection(gcs_url, source_system=255, source_component=190, dialect="common")
    try:
        result["second component 191 -> GCS port"] = second_component(onboard_port, gcs, sysid)
        result["MAVSDK mavlink_direct -> GCS port"] = asyncio.run(via_mavsdk(mavsdk_url, gcs, sysid))
    finally:
        gcs.close()
    result["sent each"] = N_SENT
    return result


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", choices=("px4", "emulator", "both"), default="both")
    args = p.parse_args()
    for backend in ("px4", "emulator") if args.backend == "both" else (args.backend,):
        print(f"== {backend}", flush=True)
        print(json.dumps(run(backend), indent=2), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
