"""The monitor's page in a real headless browser (Debian's chromium) against a fake fleet: it loads
from the monitor alone (no internet), shows every vehicle with the table's alarms, and updates.
A screenshot is kept as a test artefact (``monitor_page.png`` in the test's tmp dir)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

from sim.ports import free_tcp_port

from .conftest import Processes

pytestmark = pytest.mark.timeout(90)

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1280,1000"]


def chromium(*args: str) -> str:
    exe = shutil.which("chromium")
    if exe is None:
        pytest.fail("chromium is not installed: the page must be tested in a real browser "
                    "(apt-get install chromium; `make test` installs it)")
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def rows(dom: str) -> dict[int, tuple[str, list[str]]]:
    """Vehicle id -> (row class, cell texts) of the page's table."""
    found = {}
    for m in re.finditer(r'<tr data-vehicle="(\d+)"(?: class="([^"]*)")?>(.*?)</tr>', dom, re.S):
        found[int(m[1])] = (m[2] or "", re.findall(r"<td>(.*?)</td>", m[3]))
    return found


def test_page_shows_the_flying_vehicles_with_alarms_and_updates(procs: Processes, fleet: str,
                                                                 router: str, tmp_path: Path):
    port = free_tcp_port()
    procs.spawn([sys.executable, "-m", "companion.cli", "monitor", "--insecure", "--fleet", fleet, "--mode",
                 "client", "--connect", router, "--no-table", "--web", f"127.0.0.1:{port}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}/"
    deadline = time.monotonic() + 15
    while True:
        try:
            if b'"id":2' in urllib.request.urlopen(url + "api/snapshot", timeout=1).read():
                break
        except OSError:
            pass
        assert time.monotonic() < deadline, "monitor page never served the fleet"
        time.sleep(0.2)

    first = chromium("--dump-dom", "--virtual-time-budget=2000", url)
    time.sleep(1.0)
    second = chromium("--dump-dom", "--virtual-time-budget=2000", url)
    a, b = rows(first), rows(second)
    assert sorted(a) == sorted(b) == [0, 1, 2], first[-3000:]
    assert a[2][0] == "alarm" and "infeasible" in a[2][1][-1]  # the same alarm as the table
    assert a[1][0] == "" and a[1][1][1] == "flying"  # 1 never comes near the obstacle
    assert a[1][1][4] != b[1][1][4], "positions did not change between two loads"
    updates = int(re.search(r'data-updates="(\d+)"', second)[1])
    assert updates >= 2, "the page did not poll"
    assert re.search(r'<span id="fleet">' + fleet, second)

    shot = tmp_path / "monitor_page.png"
    chromium(f"--screenshot={shot}", "--virtual-time-budget=3000", url)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000
    print(f"screenshot: {shot}")
