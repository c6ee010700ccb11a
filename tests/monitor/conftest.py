"""Fixtures for the monitor's tests: fake fleet processes on loopback Zenoh, free ports, and a
``companion monitor`` runner. Every process started here is killed at teardown."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sim.ports import free_tcp_port

HERE = Path(__file__).resolve().parent


class Processes:
    """Starts fake fleets and monitors; kills whatever is left at teardown."""

    def __init__(self) -> None:
        self.children: list[subprocess.Popen[str]] = []

    def spawn(self, argv: list[str], **kwargs: Any) -> subprocess.Popen[str]:
        child = subprocess.Popen(argv, text=True, start_new_session=True, **kwargs)
        self.children.append(child)
        return child

    def fake_fleet(self, fleet: str, *args: str) -> subprocess.Popen[str]:
        """A fake fleet process (tests/monitor/fake_fleet.py), returned once its tokens are up."""
        child = self.spawn([sys.executable, str(HERE / "fake_fleet.py"), "--fleet", fleet, *args],
                           stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
        ready, _, _ = select.select([child.stdout], [], [], 20.0)
        assert ready and child.stdout.readline().strip() == "ready", "fake fleet did not start"
        return child

    def close(self) -> None:
        for child in self.children:
            if child.poll() is None:
                os.killpg(child.pid, signal.SIGKILL)
            child.wait()


@pytest.fixture
def procs() -> Iterator[Processes]:
    p = Processes()
    try:
        yield p
    finally:
        p.close()


@pytest.fixture
def fleet() -> str:
    """A fleet name no other test (or run) uses."""
    return f"t{uuid.uuid4().hex[:10]}"


@pytest.fixture
def router(procs: Processes, fleet: str) -> str:
    """A fake fleet acting as the Zenoh router (vehicles 0, 1, 2 and an obstacle); its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs.fake_fleet(fleet, "--mode", "router", "--listen", endpoint, "--vehicles", "0,1,2",
                     "--obstacle", "--infeasible", "2")
    return endpoint


def monitor_once_json(fleet: str | None, *args: str, wait_s: float = 1.0) -> dict[str, Any]:
    """``companion monitor --once --json`` of one fleet, or (None) of every fleet."""
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "monitor", "--insecure",
                           *(["--fleet", fleet] if fleet else []),
                           "--once", "--json", "--wait-s", str(wait_s), *args],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)
