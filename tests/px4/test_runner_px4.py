"""``fleet-sim run --px4-sitl``: bad input and faults on real PX4 SITL. A folder without PX4
exits 2 saying how to get it; one flight of three real PX4s where vehicle 1's port is taken
(left out, the port named) and vehicle 2's PX4 is killed in flight (a runner fault) while
vehicle 0 flies on and arrives. ~60-90 s of wall time and ~3 PX4 instances' CPU."""

from __future__ import annotations

import json
import socket
from collections.abc import Callable
from contextlib import AbstractContextManager as ContextManager
from pathlib import Path

import pytest

from companion.scenario import load_scenario
from sim import cli
from sim.px4sitl import bound_ports
from sim.runner import LiveRun, RunOptions

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "config" / "scenarios" / "short_keeping.toml"


def test_a_folder_without_px4_exits_2_saying_how_to_get_it(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["run", str(SHORT), "--px4-sitl", str(tmp_path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert f"--px4-sitl: {tmp_path.resolve()} is not a PX4 SITL folder: it has no run-sih.sh" in err
    assert "make px4_sitl_default" in err
    assert not (tmp_path / "o").exists()  # nothing started


def test_px4_ids_beyond_the_ports_are_refused(px4_sitl_dir: Path, tmp_path: Path) -> None:
    import msgspec

    from companion.scenario import ScenarioError

    s = load_scenario(SHORT)
    s = msgspec.structs.replace(s, vehicles=[msgspec.structs.replace(s.vehicles[0], id=12)])
    with pytest.raises(ScenarioError, match="only instances 0-9 have ports of their own"):
        LiveRun(s, tmp_path, RunOptions(px4_sitl=px4_sitl_dir, insecure=True))


@pytest.mark.px4
@pytest.mark.timeout(720)  # 300 s, and up to 420 s waiting for the SITL ports (conftest)
def test_taken_port_and_dead_px4_are_faults_and_the_others_fly_on(
        px4_sitl_dir: Path, tmp_path: Path, sitl_ports: Callable[[], ContextManager[None]]) -> None:
    import msgspec

    s = load_scenario(SHORT)
    s = msgspec.structs.replace(
        s, scenario=msgspec.structs.replace(s.scenario, duration_s=25.0, name="px4_faults"),
        obstacles=[],
        vehicles=[msgspec.structs.replace(v, target=(v.start[0] + 20.0, v.start[1], v.start[2]))
                  for v in s.vehicles[:3]])
    port = bound_ports(1)["onboard"]
    out = tmp_path / "flight"
    with sitl_ports(), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("0.0.0.0", port))
        run = LiveRun(s, out, RunOptions(px4_sitl=px4_sitl_dir, insecure=True,
                                         schedule=[(4.0, lambda r: r.kill_px4(2))]))
        summary = run.run()
    faults = summary["faults"]
    assert any("vehicle 1 left out of the flight" in f and f"udp {port}" in f for f in faults), faults
    assert any(f.startswith("px4_2 exited with code -9 at t = ") for f in faults), faults
    assert summary["left_out"] == [1] and summary["all_arrived"] is False, faults
    assert summary["vehicles"]["0"]["arrived"], summary["vehicles"]["0"]
    assert not summary["vehicles"]["2"]["arrived"]
    assert summary["collisions"] == 0
    live = json.loads((out / "live.json").read_text())
    assert live["px4_sitl"]["left_out"].keys() == {"1"}
    assert live["exit_codes"]["px4_0"] is not None  # stopped, not left running
    assert set(summary["vehicles"]) == {"0", "2"}
    assert (out / "logs" / "px4_0.log").read_bytes().count(b"Ready for takeoff!") == 1
    flown = load_scenario(out / "scenario.toml")
    assert [v.id for v in flown.vehicles] == [0, 2]
