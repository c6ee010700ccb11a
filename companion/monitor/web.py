"""The browser view: a static page (shipped in ``static/``, no CDN) polling ``/api/snapshot``.

Served by the stdlib's threading HTTP server on its own thread. The asyncio side publishes
each new snapshot as ready-encoded JSON bytes (one reference swap), so a request never waits
for the loop and the loop never waits for a slow browser. Every response carries
``Content-Security-Policy: default-src 'self'``: the page may load nothing from anywhere
else, so an operator's browser never reaches out of the monitor (and a page change that
would is refused by the browser, not discovered in the field).

Who may look: the page shows a secured fleet's live positions, so it binds to loopback unless
told otherwise (``--web PORT`` is ``127.0.0.1:PORT``). Bound to any other address it warns and
serves only to a request that shows the page's token (``?token=``, then a same-site cookie, or
``Authorization: Bearer``); every other request gets 401. A token, not TLS: a browser trusts
no certificate of the fleet's private authority, so TLS here would teach operators to click
through a certificate warning, while a token needs nothing installed. A token on plain HTTP
keeps out whoever merely reaches the port, not whoever can read the network's traffic: on an
untrusted network keep it on loopback and reach it through an SSH tunnel.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import secrets
import socket
import threading
from http import HTTPStatus
from http.cookies import SimpleCookie
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

__all__ = ["CSP", "LOOPBACK", "WebView", "is_loopback", "parse_address"]

#: Where ``--web PORT`` binds: this machine only.
LOOPBACK = "127.0.0.1"
_COOKIE = "monitor_token"

CSP = "default-src 'self'"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml"}


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` or a bare ``PORT`` / ``:PORT`` (loopback); port 0: any free port."""
    host, _, port = text.rpartition(":")
    if not port.isdigit() or int(port) > 65535:
        raise ValueError(f"--web expects PORT (loopback) or HOST:PORT (e.g. 127.0.0.1:8080), "
                         f"got {text!r}")
    return host.strip("[]") or LOOPBACK, int(port)


def is_loopback(host: str) -> bool:
    """Whether ``host`` is reachable from this machine only (``localhost``, 127/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a name: it may resolve to anything


def _static_pages() -> dict[str, tuple[bytes, str]]:
    static = resources.files(__package__) / "static"
    pages = {f"/{f.name}": (f.read_bytes(), _TYPES[ext])
             for f in static.iterdir() for ext in _TYPES if f.name.endswith(ext)}
    pages["/"] = pages["/index.html"]
    return pages


class _Server6(ThreadingHTTPServer):
    address_family = socket.AF_INET6


class WebView:
    """Serves the page and the latest snapshot until closed.

    Binding happens in the constructor, so a taken or unknown address fails here (OSError),
    before the monitor opens anything else."""

    def __init__(self, host: str, port: int, token: str | None = None) -> None:
        self._pages = _static_pages()
        self._snapshot = b"{}"
        #: Off loopback a request must show this (one is made when none is given); None on
        #: loopback without one given: anyone on this machine may look.
        self.token = token or (None if is_loopback(host) else secrets.token_urlsafe(24))
        view = self

        class Handler(BaseHTTPRequestHandler):
            def _shown_token(self) -> str:
                query = parse_qs(urlsplit(self.path).query).get("token", [""])[0]
                cookie = SimpleCookie(self.headers.get("Cookie", ""))
                bearer = self.headers.get("Authorization", "")
                return (query or (cookie[_COOKIE].value if _COOKIE in cookie else "")
                        or (bearer[7:] if bearer.startswith("Bearer ") else ""))

            def do_GET(self) -> None:  # noqa: N802 (http.server's name)
                path = self.path.split("?", 1)[0]
                if view.token is not None and not hmac.compare_digest(
                        self._shown_token().encode(), view.token.encode()):
                    self.send_error(HTTPStatus.UNAUTHORIZED,
                                    explain="open the URL with ?token= that the monitor printed")
                    return
                if path == "/api/snapshot":
                    body, kind = view._snapshot, "application/json"
                elif path in view._pages:
                    body, kind = view._pages[path]
                else:
                    self.send_error(HTTPStatus.NOT_FOUND)
                    return
                self.send_response(HTTPStatus.OK)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                if view.token is not None:  # the page's own fetches then carry it
                    self.send_header("Set-Cookie", f"{_COOKIE}={view.token}; HttpOnly; "
                                                   "SameSite=Strict; Path=/")
                self.end_headers()
                self.wfile.write(body)

            def end_headers(self) -> None:  # on every response, errors included
                self.send_header("Content-Security-Policy", CSP)
                self.send_header("X-Content-Type-Options", "nosniff")
                super().end_headers()

            def log_message(self, format: str, *args: Any) -> None:  # quiet: the table owns stdout
                pass

        server = _Server6 if ":" in host else ThreadingHTTPServer
        self._server = server((host, port), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, name="monitor-web",
                                        daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        """The page's address (with its token, when one is needed)."""
        host, port = self._server.server_address[:2]
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{port}/" + (f"?token={self.token}" if self.token else "")

    @property
    def loopback(self) -> bool:
        return is_loopback(str(self._server.server_address[0]))

    def publish(self, snapshot: dict[str, Any]) -> None:
        self._snapshot = json.dumps(snapshot, separators=(",", ":")).encode()

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join()
