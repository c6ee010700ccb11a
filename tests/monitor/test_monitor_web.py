"""The monitor's page in a real headless browser (Debian's chromium) against fake fleets: it
loads from the monitor alone (Content-Security-Policy ``default-src 'self'``; Chromium's net
log shows no request of the page outside its origin), shows every vehicle with the table's
alarms, a legend and canvases that fill the window, updates, and marks a vehicle whose
process left as gone (not OFFBOARD/armed) and an obstacle whose track stopped as stale; and,
watching the airspace (no --fleet), every fleet's vehicles with fleet and formation, coloured by
formation (rows, legend and the drawn dots agree), and a fleet whose tokens vanished as lost.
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


def rows(dom: str, kind: str = "vehicle") -> dict[str, tuple[str, list[str], str]]:
    """Row id (``fleet/id``) -> (row class, cell texts, colour drawn in) of the page's vehicle
    or obstacle table."""
    found = {}
    for m in re.finditer(r"<tr ([^>]*)>(.*?)</tr>", dom, re.S):
        attrs = dict(re.findall(r'([\w-]+)="([^"]*)"', m[1]))
        if f"data-{kind}" in attrs:
            found[attrs[f"data-{kind}"]] = (attrs.get("class", ""),
                                            re.findall(r"<td>(.*?)</td>", m[2]),
                                            attrs.get("data-colour", ""))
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
                 "client", "--connect", router, "--no-table", "--stale-after-s", "1.5",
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
    v0, v1, v2, v7 = (f"{fleet}/{v}" for v in (0, 1, 2, 7))
    assert sorted(a) == sorted(b) == [v0, v1, v2, v7], first[-3000:]
    assert a[v2][0] == "alarm" and "infeasible" in a[v2][1][-1]  # the same alarm as the table
    assert a[v1][0] == "" and a[v1][1][1:6] == [fleet, "(unnamed)", "flying", "OFFBOARD", "yes"]
    assert a[v1][1][6] != b[v1][1][6], "positions did not change between two loads"
    assert int(re.search(r'data-updates="(\d+)"', second)[1]) >= 2, "the page did not poll"
    assert re.search(r'<span id="fleet">' + fleet, second)
    assert '<table id="vehicles">' in first  # one fleet, no formation named: both columns hidden
    legend = re.findall(r'data-legend="([^"]*)"', first)
    assert legend[0] == "flying" and "target (its colour)" in legend and any(
        x.startswith("obstacle") for x in legend)
    assert rows(first, "obstacle")[f"{fleet}/crosser"][1][:2] == ["crosser", "live"]
    # the formations' table, cell for cell as the terminal's: no --config, so n is unknown
    (_, cells, _), = rows(first, "formation").values()
    assert cells[1:4] == ["(unnamed)", "0,1,2,7", "1 of \u2014"] and cells[5] == "\u2014", cells
    assert re.fullmatch(r"\d+\.\d s", cells[4]), cells
    # the views fill their half of the window, whatever its size
    wide, narrow = canvas_width(first, "top"), canvas_width(second, "top")
    assert 700 < wide < 800 and 430 < narrow < 500 and wide - narrow > 250
    assert canvas_width(first, "side") == wide

    chromium(f"--screenshot={tmp_path / 'monitor_page.png'}", "--virtual-time-budget=3000", url)
    leaver.terminate()  # its token vanishes, its obstacle track stops
    leaver.wait(10)
    wait_for(url + "api/snapshot", b'"health":"stale"', "the stale obstacle")
    after = chromium("--dump-dom", "--virtual-time-budget=2000", url)
    gone = rows(after)[v7]
    assert gone[0] == "gone" and gone[1][3:6] == ["gone (was flying)", "-", "-"], gone
    assert rows(after)[v0][0] == "" and rows(after)[v0][1][3] == "flying", rows(after)[v0]
    assert rows(after, "obstacle")[f"{fleet}/crosser"][0] == "stale"
    shot = tmp_path / "monitor_page_after.png"
    chromium(f"--screenshot={shot}", "--virtual-time-budget=3000", url)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000
    print(f"screenshots: {tmp_path}")


def pixels_of(png: Path, colour: str, top_px: int, bottom_px: int) -> int:
    """Pixels of exactly ``colour`` (``#rrggbb``) in rows [top_px, bottom_px) of a screenshot."""
    from PIL import Image

    rgb = tuple(int(colour[k:k + 2], 16) for k in (1, 3, 5))
    image = Image.open(png).convert("RGB")
    band = image.crop((0, top_px, image.width, bottom_px))
    return sum(n for n, c in band.getcolors(band.width * band.height) if c == rgb)


def test_the_airspace_page_colours_vehicles_by_formation_and_marks_a_lost_fleet(
        procs: Processes, fleet: str, tmp_path: Path):
    """Fleet A (``<fleet>``, the router) flies formation ``left`` (0, 1); fleet B (``<fleet>b``)
    flies ``left`` too (0, 1: the same ids and formation name, another fleet) and ``right``
    (2). Three formations in view: the page colours by formation on its own, one colour per
    formation (rows, legend and dots in the top view agree), names vehicles ``fleet/id``; B's
    processes killed, its header entry says lost and its rows are gone."""
    other = f"{fleet}b"
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs.fake_fleet(fleet, "--mode", "router", "--listen", router, "--vehicles", "0,1",
                     "--formation", "left")
    b_left = procs.fake_fleet(other, "--mode", "client", "--connect", router, "--vehicles", "0,1",
                              "--formation", "left", "--east-m", "60")
    b_right = procs.fake_fleet(other, "--mode", "client", "--connect", router, "--vehicles", "2",
                               "--formation", "right", "--east-m", "60")
    port = free_tcp_port()
    procs.spawn([sys.executable, "-m", "companion.cli", "monitor", "--insecure", "--mode", "client",
                 "--connect", router, "--no-table", "--web", f"127.0.0.1:{port}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}/"
    wait_for(url + "api/snapshot", b'"formation":"right"', "fleet b's formation right")
    dom = chromium("--dump-dom", "--virtual-time-budget=2000", url)
    table = rows(dom)
    a0, a1, b0, b1, b2 = f"{fleet}/0", f"{fleet}/1", f"{other}/0", f"{other}/1", f"{other}/2"
    assert sorted(table) == [a0, a1, b0, b1, b2], dom[-3000:]
    assert {k: tuple(r[1][1:3]) for k, r in table.items()} == {
        a0: (fleet, "left"), a1: (fleet, "left"), b0: (other, "left"), b1: (other, "left"),
        b2: (other, "right")}
    colour = {k: r[2] for k, r in table.items()}
    assert colour[a0] == colour[a1] and colour[b0] == colour[b1]  # a formation: one colour
    assert len({colour[a0], colour[b0], colour[b2]}) == 3  # formations apart, "left" twice too
    # coloured by formation on its own: the legend's colours are the formations'
    legend = dict(re.findall(r'data-legend="formation ([^"]*)" data-colour="([^"]*)"', dom))
    assert legend == {f"{fleet}/left": colour[a0], f"{other}/left": colour[b0],
                      f"{other}/right": colour[b2]}, dom[-3000:]
    assert '<span id="fleet">airspace</span>' in dom and '<span id="what" hidden="">' in dom
    # fleet b's vehicle 0 is 60 m east of fleet a's, 10 m from its own vehicle 1
    assert table[a0][1][10].startswith("1 10.") and table[b0][1][10].startswith("1 10.")
    assert '<table id="vehicles" class="airspace named">' in dom  # fleet, formation columns shown
    # the dots in the top view are drawn in their formation's colour (band: the views only)
    shot = tmp_path / "monitor_airspace.png"
    chromium(f"--screenshot={shot}", "--virtual-time-budget=3000", url, window="1400,900")
    drawn = {c: pixels_of(shot, c, 40, 520) for c in {colour[a0], colour[b0], colour[b2]}}
    assert all(n >= 20 for n in drawn.values()), drawn

    b_left.kill()
    b_right.kill()  # every token of fleet b vanishes
    wait_for(url + "api/snapshot", b'"health":"lost"', "fleet b lost")
    after = chromium("--dump-dom", "--virtual-time-budget=2000", url)
    assert re.search(rf'<span data-fleet="{other}" class="lost">{other}: lost', after), after[-3000:]
    assert re.search(rf'<span data-fleet="{fleet}" class="live">{fleet}: t = ', after)
    gone = rows(after)
    assert [gone[k][0] for k in (a0, a1, b0, b1, b2)] == ["", "", "gone", "gone", "gone"]
    print(f"screenshot: {shot}; formation colours {legend}, pixels drawn {drawn}")
