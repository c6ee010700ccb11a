"""Who may read the monitor's page: a bare port binds loopback and serves anyone on this
machine; any other address serves only with the token (query, then the cookie the page's own
fetches carry, or a bearer header), and the CLI warns when it binds beyond loopback."""

from __future__ import annotations

import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

from companion.monitor.web import LOOPBACK, WebView, is_loopback, parse_address
from sim.ports import free_tcp_port

pytestmark = pytest.mark.timeout(60)


def status(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str]]:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}),
                                    timeout=5) as r:
            return r.status, dict(r.headers)
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers)


def test_a_bare_port_is_loopback_and_a_host_is_kept():
    assert parse_address("8080") == (LOOPBACK, 8080)
    assert parse_address(":8080") == (LOOPBACK, 8080)
    assert parse_address("0.0.0.0:80") == ("0.0.0.0", 80)
    assert parse_address("[::1]:80") == ("::1", 80)
    with pytest.raises(ValueError, match="--web expects PORT"):
        parse_address("0.0.0.0:http")
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    assert not is_loopback("monitor.example")  # a name may resolve anywhere


def test_loopback_serves_without_a_token():
    view = WebView(LOOPBACK, 0)
    try:
        assert view.loopback and view.token is None and "token" not in view.url
        assert status(view.url + "api/snapshot")[0] == 200
    finally:
        view.close()


def test_beyond_loopback_only_the_token_is_served():
    view = WebView("0.0.0.0", 0)
    try:
        assert not view.loopback and view.token and len(view.token) >= 32
        port = view.url.split(":")[2].split("/")[0]
        base = f"http://127.0.0.1:{port}"
        for path in ("/", "/index.html", "/api/snapshot", "/monitor.js"):
            assert status(base + path)[0] == 401, path
        assert status(base + "/api/snapshot?token=wrong")[0] == 401
        assert status(base + "/api/snapshot", {"Authorization": "Bearer wrong"})[0] == 401
        code, headers = status(f"{base}/?token={view.token}")
        assert code == 200 and f"monitor_token={view.token}" in headers["Set-Cookie"]
        assert "HttpOnly" in headers["Set-Cookie"] and "SameSite=Strict" in headers["Set-Cookie"]
        # the page's fetch of /api/snapshot carries the cookie, a script the bearer header
        assert status(base + "/api/snapshot", {"Cookie": f"monitor_token={view.token}"})[0] == 200
        assert status(base + "/api/snapshot", {"Authorization": f"Bearer {view.token}"})[0] == 200
    finally:
        view.close()


def _monitor(web: str) -> tuple[str, str]:
    """Start ``companion monitor --web WEB`` (a lone peer: no router needed), return its
    stderr lines up to the page's address, and the address."""
    proc = subprocess.Popen([sys.executable, "-m", "companion.cli", "monitor", "--insecure",
                             "--fleet", "x", "--mode", "peer", "--listen", "tcp/127.0.0.1:0",
                             "--no-table", "--web", web],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        deadline = time.time() + 30
        while time.time() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith("monitor page: "):
                url = line.removeprefix("monitor page: ").strip()
                return "".join(lines), url
        pytest.fail("the monitor printed no page address: " + "".join(lines))
    finally:
        proc.terminate()
        proc.wait(10)


def test_the_cli_warns_beyond_loopback_and_prints_the_token():
    out, url = _monitor(f"0.0.0.0:{free_tcp_port()}")
    assert "warning: --web 0.0.0.0:" in out and "token" in out
    assert "?token=" in url and len(url.split("?token=")[1]) >= 32
    out, url = _monitor(str(free_tcp_port()))
    assert "warning" not in out and url.startswith("http://127.0.0.1:") and "token" not in url
