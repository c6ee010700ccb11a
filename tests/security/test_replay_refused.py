"""`fleet-sim replay` counts what the bus refused: replayed into the secured fleet's own keys,
the replay credential is denied every sample by the router's access control, and the replay
says so and exits 1 (it used to print "replayed N messages" and exit 0); under another fleet
name every sample gets through."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from companion import pki
from companion.monitor.record import Recorder
from companion.schema import SCHEMA_VERSION, MissionGo, VehicleState, encode

from .conftest import FLEET, Sessions


def _recording(path: Path, n: int = 40) -> Path:
    recorder = Recorder(path, FLEET)
    recorder.record_sample(f"fleet/{FLEET}/mission", encode(MissionGo(SCHEMA_VERSION, 1.0)))
    for i in range(n):
        state = VehicleState(SCHEMA_VERSION, 1, 1.0 + 0.05 * i, (0.1 * i, 0.0, -10.0),
                             (2.0, 0.0, 0.0), (0.0, 0.0, 0.0), (50.0, 0.0, -10.0), 1, "OFFBOARD",
                             True, 0, "flying")
        recorder.record_sample(f"fleet/{FLEET}/vehicles/1/state", encode(state))
    recorder.close()
    return path


def _replay(path: Path, authority: Path, router: str, *fleet: str) -> subprocess.CompletedProcess[str]:
    c = pki.credentials(authority, "replay")
    return subprocess.run([sys.executable, "-m", "sim.cli", "replay", str(path), "--speed", "0",
                           "--wait-s", "0.5", "--mode", "client", "--connect", router,
                           "--tls-ca", str(authority / pki.CA_CERT), "--tls-certificate",
                           str(c.certificate_pem), "--tls-private-key", str(c.private_key_pem),
                           *fleet], capture_output=True, text=True, timeout=60)


def test_a_replay_the_bus_refuses_entirely_says_so_and_exits_1(sessions: Sessions, authority: Path,
                                                               router: str, tmp_path: Path) -> None:
    path = _recording(tmp_path / "flight.mcap")
    denied = _replay(path, authority, router)
    assert denied.returncode == 1, (denied.stdout, denied.stderr)
    assert "0 of 41 samples came back over the bus, 41 refused" in denied.stdout, denied.stdout
    assert "the bus refused every sample" in denied.stderr and "--fleet" in denied.stderr

    allowed = _replay(path, authority, router, "--fleet", "replay-flight")
    assert allowed.returncode == 0, (allowed.stdout, allowed.stderr)
    assert "refused" not in allowed.stdout and "refused" not in allowed.stderr, allowed
    assert allowed.stdout.startswith("replayed 41 messages"), allowed.stdout
