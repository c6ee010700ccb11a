"""Two fleets in one airspace, live: their own names, mission controls and go signals, one Zenoh
router, the same vehicle ids, flying the same line head-on (config/scenarios/airspace/). Each
fleet avoids the other's vehicles. Secured as README "Security" says: one authority for the
airspace, its router `--airspace`, each flight `--connect ... --pki` with credentials issued from
it. ~90 s of wall time (both flights at once)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from companion import pki
from companion.monitor.record import read_recording
from companion.schema import VehicleState
from sim.ports import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
AIRSPACE = ROOT / "config" / "scenarios" / "airspace"
pytestmark = pytest.mark.timeout(300)


def states(out: Path) -> dict[int, list[VehicleState]]:
    by_id: dict[int, list[VehicleState]] = {}
    for m in read_recording(out / "flight.mcap").messages:
        if isinstance(m.record, VehicleState) and m.record.status in ("flying", "arrived"):
            by_id.setdefault(m.record.id, []).append(m.record)
    return by_id


def min_distance(a: list[VehicleState], b: list[VehicleState]) -> float:
    """Smallest distance between two vehicles over the time both flew (wall clock, 20 Hz)."""
    ta = np.array([s.t_meas_s for s in a])
    tb = np.array([s.t_meas_s for s in b])
    grid = np.arange(max(ta[0], tb[0]), min(ta[-1], tb[-1]), 0.05)
    assert len(grid) > 100, "the two fleets never flew at the same time"
    pa = np.column_stack([np.interp(grid, ta, [s.position_ned_m[k] for s in a]) for k in range(3)])
    pb = np.column_stack([np.interp(grid, tb, [s.position_ned_m[k] for s in b]) for k in range(3)])
    return float(np.linalg.norm(pa - pb, axis=1).min())


def test_two_fleets_on_one_router_fly_through_each_other_without_collision(tmp_path: Path) -> None:
    authority = tmp_path / "airspace-pki"
    pki.init_ca(authority, "airspace", days=1.0)
    pki.issue(authority, "router", days=1.0)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    router = subprocess.Popen([sys.executable, "-m", "sim.cli", "router", "--listen", endpoint,
                               "--airspace", "--credentials", str(authority)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(2.0)
        runs = {name: subprocess.Popen(
            [sys.executable, "-m", "sim.cli", "run", str(AIRSPACE / f"{name}.toml"),
             "--out", str(tmp_path / name), "--connect", endpoint, "--pki", str(authority)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT) for name in ("north", "south")}
        outputs = {name: p.communicate(timeout=280)[0].decode() for name, p in runs.items()}
    finally:
        router.terminate()
        router.wait(10)
    for name, p in runs.items():
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert p.returncode == 0 and summary["collisions"] == 0 and summary["all_arrived"], \
            outputs[name][-2000:]
        logs = (tmp_path / name / "logs" / "companion_0.log").read_text()
        assert '"event": "fleet_heard"' in logs  # it heard the other fleet
        assert '"event": "insecure_bus"' not in logs
        assert pki.role_of(tmp_path / name / "pki" / "vehicle-0.pem") == "vehicle-0"
        # agreement observed across processes: the pair flew one common acceleration
        agreement = json.loads((tmp_path / name / "live.json").read_text())["agreement"]
        assert agreement["ticks"] >= 200 and agreement["fraction"] >= 0.99, agreement
        print(f"{name}: agreement {agreement}")
    north, south = states(tmp_path / "north"), states(tmp_path / "south")
    closest = min(min_distance(north[i], south[j]) for i in north for j in south)
    # d_safe is 1 m: two vehicles nearer than that would have collided
    assert closest > 1.0, f"fleets came within {closest:.2f} m"
    print(f"closest approach between the fleets: {closest:.2f} m")
