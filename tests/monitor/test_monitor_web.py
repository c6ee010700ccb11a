"""The monitor's page in a real headless browser (Debian's chromium) against fake fleets: it
loads from the monitor alone (Content-Security-Policy ``default-src 'self'``; Chromium's net
log shows no request of the page outside its origin), shows every vehicle with the table's
alarms, a legend and canvases that fill the window, updates, and marks a vehicle whose
process left as gone (not OFFBOARD/armed) and an obstacle whose track stopped as stale.
Screenshots are kept as test artefacts (``monitor_page*.png`` in the test's tmp dir)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from companion.monitor.web import CSP
from sim.ports import free_tcp_port

from .conftest import Processes

pytestmark = pytest.mark.timeout(120)

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  # the browser's own background requests (updates, sign-in) never leave the machine
                  "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1"]


def chromium(*args: str, window: str = "1400,900") -> str:
    exe = shutil.which("chromium")
    if exe is None:
        pytest.fail("chromium is not installed: the page must be tested in a real browser "
                    "(apt-get install chromium; `make test` installs it)")
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.run([exe, *CHROMIUM_FLAGS, f"--window-size={window}",
                               f"--user-data-dir={profile}", *args],
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def rows(dom: str, kind: str = "vehicle") -> dict[str, tuple[str, list[str]]]:
    """Row id -> (row class, cell texts) of the page's vehicle or obstacle table."""
    found = {}
    for m in re.finditer(rf'<tr data-{kind}="([^"]+)"(?: class="([^"]*)")?>(.*?)</tr>', dom, re.S):
        found[m[1]] = (m[2] or "", re.findall(r"<td>(.*?)</td>", m[3]))
    return found


def canvas_width(dom: str, name: str) -> int:
    return int(re.search(rf'<canvas id="{name}" width="(\d+)"', dom)[1])


def page_requests(net_log: Path, origin: str) -> list[str]:
    """URLs of every request the page made (initiated by it, or its top-level load), from
    Chromium's net log; the browser's own background requests have no page initiator."""
    log = json.loads(net_log.read_text())
    start_job = log["constants"]["logEventTypes"]["URL_REQUEST_START_JOB"]
    urls = []
    for event in log["events"]:
        params = event.get("params", {})
        if event["type"] == start_job and "url" in params and (
                params.get("initiator") == origin or params.get("request_type") == "main frame"):
            urls.append(params["url"])
    return urls


def wait_for(url: str, needle: bytes, what: str, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if needle in urllib.request.urlopen(url, timeout=1).read():
                return
        except OSError:
            pass
        assert time.monotonic() < deadline, f"monitor page never showed {what}"
        time.sleep(0.2)


def test_page_shows_the_fleet_marks_gone_and_stale_and_stays_on_its_origin(
        procs: Processes, fleet: str, tmp_path: Path):
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs.fake_fleet(fleet, "--mode", "router", "--listen", router, "--vehicles", "0,1,2",
                     "--infeasible", "2")
    leaver = procs.fake_fleet(fleet, "--mode", "client", "--connect", router, "--vehicles", "7",
                              "--obstacle")
    port = free_tcp_port()
    procs.spawn([sys.executable, "-m", "companion.cli", "monitor", "--insecure", "--fleet", fleet, "--mode",
                 "client", "--connect", router, "--no-table", "--stale-after-s", "0.5",
                 "--web", f"127.0.0.1:{port}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    origin = f"http://127.0.0.1:{port}"
    url = origin + "/"
    wait_for(url + "api/snapshot", b'"id":7', "the fleet")
    for path in ("", "plot.js", "api/snapshot", "nothing-here"):
        try:
            headers = urllib.request.urlopen(url + path, timeout=5).headers
        except urllib.error.HTTPError as exc:  # the 404 carries it too
            assert exc.code == 404
            headers = exc.headers
        assert headers["Content-Security-Policy"] == CSP == "default-src 'self'"

    net_log = tmp_path / "net.json"
    first = chromium("--dump-dom", "--virtual-time-budget=2000", f"--log-net-log={net_log}", url,
                     window="1600,1000")
    requests = page_requests(net_log, origin)
    assert [u for u in requests if not u.startswith(origin + "/")] == []
    paths = {u[len(origin):] for u in requests}
    assert {"/", "/plot.js", "/monitor.js", "/monitor.css", "/api/snapshot"} <= paths, paths
    second = chromium("--dump-dom", "--virtual-time-budget=2000", url, window="1000,800")

    a, b = rows(first), rows(second)
    assert sorted(a) == sorted(b) == ["0", "1", "2", "7"], first[-3000:]
    assert a["2"][0] == "alarm" and "infeasible" in a["2"][1][-1]  # the same alarm as the table
    assert a["1"][0] == "" and a["1"][1][1:4] == ["flying", "OFFBOARD", "yes"]
    assert a["1"][1][4] != b["1"][1][4], "positions did not change between two loads"
    assert int(re.search(r'data-updates="(\d+)"', second)[1]) >= 2, "the page did not poll"
    assert re.search(r'<span id="fleet">' + fleet, second)
    legend = re.findall(r'data-legend="([^"]*)"', first)
    assert legend[0] == "flying" and "target (its colour)" in legend and any(
        x.startswith("obstacle") for x in legend)
    assert rows(first, "obstacle")["crosser"][1][:2] == ["crosser", "live"]
    # the views fill their half of the window, whatever its size
    wide, narrow = canvas_width(first, "top"), canvas_width(second, "top")
    assert 700 < wide < 800 and 430 < narrow < 500 and wide - narrow > 250
    assert canvas_width(first, "side") == wide

    chromium(f"--screenshot={tmp_path / 'monitor_page.png'}", "--virtual-time-budget=3000", url)
    leaver.terminate()  # its token vanishes, its obstacle track stops
    leaver.wait(10)
    wait_for(url + "api/snapshot", b'"health":"stale"', "the stale obstacle")
    after = chromium("--dump-dom", "--virtual-time-budget=2000", url)
    gone = rows(after)["7"]
    assert gone[0] == "gone" and gone[1][1:4] == ["gone (was flying)", "-", "-"], gone
    assert rows(after)["0"][0] == "" and rows(after)["0"][1][1] == "flying"
    assert rows(after, "obstacle")["crosser"][0] == "stale"
    shot = tmp_path / "monitor_page_after.png"
    chromium(f"--screenshot={shot}", "--virtual-time-budget=3000", url)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000
    print(f"screenshots: {tmp_path}")
