"""One real short live flight (config/scenarios/short_keeping.toml, ~40 s wall): the runner's
recording ``flight.mcap`` reads soundly in independent readers (``mcap_check``), carries the
scenario's name in its topics, and reports the same summary as the live ``summary.json``; so
does a recording of that recording replayed on a bus (at 8x) by ``companion monitor --record``.

Tolerance: the vehicle tracks are built from the very same samples by the same code
(:func:`sim.track.resample`), so everything about vehicles must be equal. Obstacles differ in
source: the live summary uses the scenario's true obstacle, the report the recorded tracks;
they are stamped with their measurement time and move in straight lines, so resampling them is
exact up to float rounding (measured 2e-15 m): 1e-6 m.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from companion.bus import zenoh_config
from companion.config import ZenohSettings
from companion.scenario import load_scenario
from sim.ports import free_tcp_port
from sim.report import report
from sim.runner import run_live

from .mcap_check import check_recording

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "config" / "scenarios" / "short_keeping.toml"
OBSTACLE_TOLERANCE_M = 1e-6
pytestmark = pytest.mark.timeout(300)


def assert_same(live: dict, rep: dict) -> None:
    assert rep.keys() == live.keys()
    for key in ("scenario", "duration_s", "collisions", "min_separation_m", "all_arrived"):
        assert rep[key] == live[key], key
    assert rep["min_obstacle_clearance_m"] == pytest.approx(live["min_obstacle_clearance_m"],
                                                            abs=OBSTACLE_TOLERANCE_M)
    assert rep["vehicles"].keys() == live["vehicles"].keys()
    for vid, v in live["vehicles"].items():
        r = rep["vehicles"][vid]
        for key in ("arrived", "arrival_time_s", "path_length_m", "min_neighbour_distance_m"):
            assert r[key] == v[key], (vid, key)
        for oid, d in v["min_obstacle_distance_m"].items():
            assert r["min_obstacle_distance_m"][oid] == pytest.approx(d, abs=OBSTACLE_TOLERANCE_M)


def test_a_recorded_flight_and_its_replay_report_the_same_as_the_live_summary(procs, tmp_path):
    live_dir = tmp_path / "live"
    live = run_live(load_scenario(SHORT), live_dir)
    live.pop("live")
    assert live == json.loads((live_dir / "summary.json").read_text())

    # Sound for independent readers and Foxglove, and topics named after the scenario (the
    # same every run, so a saved Foxglove layout fits the next flight).
    seen = check_recording(live_dir / "flight.mcap")
    assert all(t.startswith("fleet/short_keeping/") for t in seen["topics"]), seen["topics"]
    assert {f"fleet/short_keeping/vehicles/{v}/state" for v in range(5)} <= set(seen["topics"])

    assert_same(live, report(live_dir / "flight.mcap", tmp_path / "report"))
    assert (tmp_path / "report" / "trajectories.png").exists()

    # Replay onto a fresh router (secured by the flight's authority) under a replay's name (the
    # only keys the replay role may publish: fleet/replay-*/), recorded again by the monitor
    # watching that name, as an operator would.
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    pki = live_dir / "pki"
    bench = ZenohSettings(listen=[endpoint], tls_ca=str(pki / "ca.pem"),
                          tls_certificate=str(pki / "router.pem"),
                          tls_private_key=str(pki / "router.key"))
    router = zenoh.open(zenoh_config(bench, mode="router", fleet="short_keeping"))
    second = tmp_path / "replayed.mcap"
    try:
        # The run's fleet file names the fleet; the flags point it at the replay's router.
        monitor = procs.spawn([sys.executable, "-m", "companion.cli", "monitor", "--config",
                               str(live_dir / "fleet.toml"), "--fleet", "replay-bench",
                               "--mode", "client", "--connect",
                               endpoint, "--no-table", "--record", str(second)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(2.0)
        replay = subprocess.run([sys.executable, "-m", "sim.cli", "replay",
                                 str(live_dir / "flight.mcap"), "--mode", "client", "--connect",
                                 endpoint, "--speed", "8", "--wait-s", "0.5",
                                 "--config", str(live_dir / "fleet.toml"),
                                 "--tls-certificate", str(pki / "replay.pem"),
                                 "--tls-private-key", str(pki / "replay.key"),
                                 "--fleet", "replay-bench"],
                                capture_output=True, text=True, timeout=120)
        assert replay.returncode == 0, replay.stderr
        time.sleep(0.5)
        monitor.send_signal(signal.SIGINT)
        assert monitor.wait(timeout=10) == 0, monitor.stderr.read()
    finally:
        router.close()
    # A monitor's recording has no scenario metadata: the operator states what to judge.
    out = subprocess.run([sys.executable, "-m", "sim.cli", "report", str(second), "--out",
                          str(tmp_path / "report2"), "--name", "short_keeping", "--d-safe-m", "1.0",
                          "--arrival-radius-m", "2.0", "--duration-s", str(live["duration_s"])],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert_same(live, json.loads((tmp_path / "report2" / "summary.json").read_text()))

