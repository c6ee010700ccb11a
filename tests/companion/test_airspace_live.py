"""Two fleets in one airspace, live: their own names, mission controls and go signals, one Zenoh
router, the same vehicle ids, flying the same line head-on (config/scenarios/airspace/). Each
fleet avoids the other's vehicles. Secured as README "Security" says: one authority for the
airspace, its router `--airspace --admit` both fleets, each flight `--connect ... --pki --admit`
the other, with credentials issued from it for its own fleet. ~90 s of wall time (both flights
at once)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion import pki
from companion.monitor.record import read_recording
from companion.scenario import load_scenario
from companion.schema import DecisionMsg, MissionGo, VehicleState
from sim.mission import agreement
from sim.ports import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
AIRSPACE = ROOT / "config" / "scenarios" / "airspace"
#: Distance between the two members of each pair of two_formations.toml (its targets too).
SPACING_M = 6.0
pytestmark = pytest.mark.timeout(300)


def states(out: Path) -> dict[int, list[VehicleState]]:
    by_id: dict[int, list[VehicleState]] = {}
    for m in read_recording(out / "flight.mcap").messages:
        if isinstance(m.record, VehicleState) and m.record.status in ("flying", "arrived"):
            by_id.setdefault(m.record.id, []).append(m.record)
    return by_id


def distances(a: list[VehicleState], b: list[VehicleState]) -> np.ndarray:
    """Distance between two vehicles over the time both flew (wall clock, 20 Hz)."""
    ta = np.array([s.t_meas_s for s in a])
    tb = np.array([s.t_meas_s for s in b])
    grid = np.arange(max(ta[0], tb[0]), min(ta[-1], tb[-1]), 0.05)
    assert len(grid) > 100, "the two fleets never flew at the same time"
    pa = np.column_stack([np.interp(grid, ta, [s.position_ned_m[k] for s in a]) for k in range(3)])
    pb = np.column_stack([np.interp(grid, tb, [s.position_ned_m[k] for s in b]) for k in range(3)])
    return np.linalg.norm(pa - pb, axis=1)


def min_distance(a: list[VehicleState], b: list[VehicleState]) -> float:
    return float(distances(a, b).min())


def test_two_fleets_on_one_router_fly_through_each_other_without_collision(tmp_path: Path) -> None:
    authority = tmp_path / "airspace-pki"
    pki.init_ca(authority, "airspace", days=1.0)
    pki.issue(authority, "router", days=1.0)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    router = subprocess.Popen([sys.executable, "-m", "sim.cli", "router", "--listen", endpoint,
                               "--airspace", "--credentials", str(authority),
                               "--admit", "north", "--admit", "south"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(2.0)
        runs = {name: subprocess.Popen(
            [sys.executable, "-m", "sim.cli", "run", str(AIRSPACE / f"{name}.toml"),
             "--out", str(tmp_path / name), "--connect", endpoint, "--pki", str(authority),
             "--admit", other],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            for name, other in (("north", "south"), ("south", "north"))}
        outputs = {name: p.communicate(timeout=280)[0].decode() for name, p in runs.items()}
    finally:
        router.terminate()
        router.wait(10)
    for name, p in runs.items():
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert p.returncode == 0 and summary["collisions"] == 0 and summary["all_arrived"], \
            outputs[name][-2000:]
        # one log per companion process (companion_0.log; companions_0-1.log when packed)
        logs = "".join(f.read_text() for f in (tmp_path / name / "logs").glob("companion*.log"))
        assert '"event": "fleet_heard"' in logs  # it heard the other fleet
        assert '"event": "insecure_bus"' not in logs
        assert pki.role_of(tmp_path / name / "pki" / "vehicle-0.pem") == "vehicle-0"
        assert pki.fleet_of(tmp_path / name / "pki" / "vehicle-0.pem") == name
        live = json.loads((tmp_path / name / "live.json").read_text())
        assert live["refused_fleets"] == {}  # the other fleet is admitted: heard, not refused
        # agreement observed across processes: the pair flew one common acceleration
        agreement = json.loads((tmp_path / name / "live.json").read_text())["agreement"]
        assert agreement["ticks"] >= 200 and agreement["fraction"] >= 0.99, agreement
        print(f"{name}: agreement {agreement}")
    north, south = states(tmp_path / "north"), states(tmp_path / "south")
    closest = min(min_distance(north[i], south[j]) for i in north for j in south)
    # d_safe is 1 m: two vehicles nearer than that would have collided
    assert closest > 1.0, f"fleets came within {closest:.2f} m"
    print(f"closest approach between the fleets: {closest:.2f} m")


def monitor_once(endpoint: str) -> dict:
    """``companion monitor --once --json`` without a fleet: the (plain) airspace as it is now."""
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "monitor", "--insecure", "--mode", "client",
                           "--connect", endpoint, "--once", "--json", "--wait-s", "1.5"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_two_formations_cross_in_one_flight_each_flying_its_own_and_the_monitor_sees_them(
        tmp_path: Path) -> None:
    """Two formations of one fleet in one ``fleet-sim run`` (~45 s of wall time): pairs
    ``northbound`` (0, 1) and ``eastbound`` (2, 3) of fleet ``two_formations`` cross at right
    angles, each agreeing on its own plan (bent at the crossing, back in shape on its targets).
    Judged: the summary (0 collisions, all arrived), the closest approach between the formations (>
    d_safe), the agreement observed within each formation (>= 99 % of its member ticks, from the
    recorded decisions) and each pair's spacing back to 6 m (+-0.5 m) at the
    end; and the monitor, started
    before the flight with no fleet named: mid-flight it lists the four vehicles with their
    fleet and formation, and its recording of the airspace keeps both per vehicle."""
    scenario = load_scenario(AIRSPACE / "two_formations.toml")
    formation_of = {v.id: v.formation or "" for v in scenario.vehicles}
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = subprocess.Popen([sys.executable, "-m", "sim.cli", "router", "--listen", endpoint,
                               "--insecure"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    record = tmp_path / "airspace.mcap"
    monitor = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "monitor", "--insecure", "--mode", "client",
         "--connect", endpoint, "--no-table", "--record", str(record)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        run = subprocess.Popen(
            [sys.executable, "-m", "sim.cli", "run", str(AIRSPACE / "two_formations.toml"), "--out",
             str(tmp_path / "out"), "--connect", endpoint, "--insecure"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        seen: dict = {}
        deadline = time.monotonic() + 150
        while run.poll() is None and time.monotonic() < deadline:
            snap = monitor_once(endpoint)
            if sum(v["status"] == "flying" for v in snap["vehicles"]) == 4:
                seen = snap
                break
            time.sleep(1.0)
        output = run.communicate(timeout=280)[0].decode()
    finally:
        monitor.send_signal(signal.SIGINT)
        monitor_err = monitor.communicate(timeout=30)[1]
        router.terminate()
        router.wait(10)
    out = tmp_path / "out"
    summary = json.loads((out / "summary.json").read_text())
    assert run.returncode == 0 and summary["collisions"] == 0 and summary["all_arrived"], \
        output[-2000:]

    # the monitor found the fleet by its tokens and named every vehicle's formation
    assert seen, "the monitor never listed the four vehicles flying"
    assert [(f["name"], f["formations"], f["health"]) for f in seen["fleets"]] == [
        (scenario.name, ["eastbound", "northbound"], "live")]
    assert {v["id"]: (v["fleet"], v["formation"]) for v in seen["vehicles"]} == {
        vid: (scenario.name, f) for vid, f in formation_of.items()}
    # ... and its recording of the airspace keeps fleet (topic) and formation (state) per vehicle
    assert monitor.returncode == 0, monitor_err
    recorded = {(m.topic, m.record.formation) for m in read_recording(record).messages
                if isinstance(m.record, VehicleState)}
    assert recorded == {(f"fleet/{scenario.name}/vehicles/{vid}/state", f)
                        for vid, f in formation_of.items()}

    flight = read_recording(out / "flight.mcap").messages
    t0_s = next(m.record.t0_s for m in flight if isinstance(m.record, MissionGo))
    decisions = [m.record for m in flight
                 if isinstance(m.record, DecisionMsg) and m.record.t_s >= t0_s]
    by_id = states(out)
    members = {f: sorted(vid for vid in by_id if formation_of[vid] == f)
               for f in ("northbound", "eastbound")}
    assert members == {"northbound": [0, 1], "eastbound": [2, 3]}
    for name, ids in members.items():
        own = [d for d in decisions if d.id in ids]
        agreed = agreement(own, formation_of)
        spacing = distances(by_id[ids[0]], by_id[ids[1]])
        print(f"{name}: agreement {agreed}, spacing {spacing.min():.2f}-{spacing.max():.2f} m, "
              f"{spacing[-1]:.2f} m at the end (6 m at the start), formation_broken in "
              f"{sum(d.formation_broken for d in own)} of {len(own)} decisions")
        assert agreed["ticks"] >= 200 and agreed["fraction"] >= 0.99, (name, agreed)
        # the crossing bends a pair (the engine breaks formation to avoid the other one, and
        # says so: formation_broken); on its targets it is back in its 6 m shape
        assert abs(spacing[-1] - SPACING_M) < 0.5, (name, spacing[-1])
    closest = min(min_distance(by_id[i], by_id[j])
                  for i in members["northbound"] for j in members["eastbound"])
    assert closest > scenario.limits.d_safe_m, f"the formations came within {closest:.2f} m"
    print(f"closest approach between the formations: {closest:.2f} m "
          f"(d_safe {scenario.limits.d_safe_m} m); summary min separation "
          f"{summary['min_separation_m']:.2f} m; monitor recorded {len(recorded)} vehicles")
