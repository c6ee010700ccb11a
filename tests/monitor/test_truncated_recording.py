"""A recording cut short is never judged a pass and always says "truncated": cut at 90 % it
exits 1 (it exited 0 with all arrived), cut at 1 % or after 310 bytes (before the mission go)
it says "truncated" rather than only "no MissionGo"; a file missing only its closing magic is
not whole either."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.monitor.record import Recorder, read_recording
from companion.schema import SCHEMA_VERSION, MissionGo, VehicleState, encode

T0_S = 1_700_000_000.0
DURATION_S = 25.0


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A whole recording of two vehicles that arrive at t = 10 s, one chunk per ~50 ms."""
    path = tmp_path_factory.mktemp("rec") / "flight.mcap"
    rec = Recorder(path, "f", metadata={"scenario": "cut", "duration_s": str(DURATION_S),
                                        "d_safe_m": "1.0", "arrival_radius_m": "2.0"},
                   flush_every_s=0.05)
    rec.record_sample("fleet/f/mission", encode(MissionGo(SCHEMA_VERSION, T0_S)), int(T0_S * 1e9))
    for k in range(int(DURATION_S / 0.1) + 1):
        t_s, x = T0_S + 0.1 * k, min(40.0, 0.4 * k)
        for vid in (0, 1):
            state = VehicleState(SCHEMA_VERSION, vid, t_s, (x, 10.0 * vid, -10.0),
                                 (4.0 if x < 40 else 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                 (40.0, 10.0 * vid, -10.0), vid, "OFFBOARD", True, 0,
                                 "arrived" if x >= 40 else "flying")
            rec.record_sample(f"fleet/f/vehicles/{vid}/state", encode(state), int((t_s + 0.01) * 1e9))
        if k % 10 == 0:
            time.sleep(0.06)  # let the writer close chunks along the way, as in a real flight
    rec.close()
    return path.read_bytes()


def _report(tmp_path: Path, data: bytes) -> subprocess.CompletedProcess[str]:
    path = tmp_path / "cut.mcap"
    path.write_bytes(data)
    return subprocess.run([sys.executable, "-m", "sim.cli", "report", str(path), "--out",
                           str(tmp_path / "report")], capture_output=True, text=True, timeout=60)


def test_the_whole_recording_passes(tmp_path, flight):
    whole = _report(tmp_path, flight)
    assert whole.returncode == 0, whole.stderr
    assert '"all_arrived": true' in whole.stdout and "truncated" not in whole.stderr


@pytest.mark.parametrize("fraction", [0.9, 0.5])
def test_a_recording_cut_after_the_arrivals_says_truncated_and_exits_1(tmp_path, flight, fraction):
    cut = _report(tmp_path, flight[:int(len(flight) * fraction)])
    assert '"all_arrived": true' in cut.stdout  # what it holds is judged...
    assert cut.returncode == 1, (cut.stdout, cut.stderr)  # ...but a cut flight is no pass
    assert "recording truncated" in cut.stderr, cut.stderr


@pytest.mark.parametrize("size", [0, 5, 310, "1 %"])
def test_a_recording_cut_before_the_go_says_truncated(tmp_path, flight, size):
    n = int(len(flight) * 0.01) if size == "1 %" else size
    cut = _report(tmp_path, flight[:n])
    assert cut.returncode == 2, (cut.stdout, cut.stderr)
    assert "recording truncated" in cut.stderr, cut.stderr
    assert "no MissionGo" in cut.stderr or size in (0, 5), cut.stderr


def test_a_file_without_its_closing_magic_is_not_whole(tmp_path, flight):
    path = tmp_path / "nearly.mcap"
    path.write_bytes(flight[:-1])
    assert read_recording(path).complete is False
    path.write_bytes(flight)
    assert read_recording(path).complete is True
