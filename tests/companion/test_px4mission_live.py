"""A ground station's mission taken by a formation, live (emulator with its GCS links, real
companions, secured bus): two vehicles with ``[mission] source = "px4"``; a pymavlink ground
station on vehicle 0's GCS link uploads a mission with a DO_JUMP (refused: a STATUSTEXT comes
back, nothing changes), then 4 waypoints and a NAV_LAND. Vehicle 0, the leader, publishes it as
the formation's route, both members accept it and fly on it. The short part of
``benchmarks/bench_px4_mission_live.py``, whose longer flight goes on to fly every waypoint and
land (its output: ``benchmarks/bench_px4_mission_live.out.txt``)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(120)


def _bench():  # type: ignore[no-untyped-def]
    path = ROOT / "benchmarks" / "bench_px4_mission_live.py"
    spec = importlib.util.spec_from_file_location("bench_px4_mission_live", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_a_mission_uploaded_to_the_leader_becomes_its_formations_route(tmp_path: Path) -> None:
    bench = _bench()
    run, gcs, live, wall_s = bench.fly(tmp_path, 7.0)
    assert gcs.error is None, repr(gcs.error)
    sent = bench.published(run)
    print(f"wall {wall_s:.1f} s; GCS acks {gcs.acks}; STATUSTEXT {gcs.texts}; "
          f"published {[(p['action'], p['accepted']) for p in sent]}")
    assert gcs.acks == [0, 0]  # PX4 stores both missions; the leader refuses the first
    assert any(t.startswith("Mission refused: item 2: DO_JUMP") for t in gcs.texts), gcs.texts
    assert "Mission: 4 wp, then land" in gcs.texts, gcs.texts
    assert sent and sent[0]["action"] == "route" and sent[0]["accepted"] == [0, 1], sent
    assert sent[0]["waypoints"] == 4
    seq = sent[0]["seq"]
    for v in (0, 1):
        mine = [s for s in run.states if s.id == v]
        before = [s for s in mine if s.route_id == 0]
        assert before and all(s.status != "landing" for s in before), v  # the refusal changed nothing
        on_route = [s for s in mine if s.route_id == seq]
        assert on_route, (v, sorted({s.route_id for s in mine}))
        assert min(s.t_meas_s for s in on_route) > max(s.t_meas_s for s in before)
    logs = [json.loads(line) for v in (0, 1) for line in
            (run.out_dir / "logs" / f"companion_{v}.log").read_text().splitlines()
            if '"route_set"' in line]
    assert sorted(e["seq"] for e in logs) == [seq, seq], logs
    assert live["collisions"] == 0, json.dumps(live, indent=1)
