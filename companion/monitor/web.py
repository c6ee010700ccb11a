"""The browser view: a static page (shipped in ``static/``, no CDN) polling ``/api/snapshot``.

Served by the stdlib's threading HTTP server on its own thread. The asyncio side publishes
each new snapshot as ready-encoded JSON bytes (one reference swap), so a request never waits
for the loop and the loop never waits for a slow browser. Every response carries
``Content-Security-Policy: default-src 'self'``: the page may load nothing from anywhere
else, so an operator's browser never reaches out of the monitor (and a page change that
would is refused by the browser, not discovered in the field).
"""

from __future__ import annotations

import json
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

__all__ = ["CSP", "WebView", "parse_address"]

CSP = "default-src 'self'"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml"}


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (port 0: any free port); a bare port is refused (say which host)."""
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or int(port) > 65535:
        raise ValueError(f"--web expects HOST:PORT (e.g. 127.0.0.1:8080), got {text!r}")
    return host.strip("[]"), int(port)


def _static_pages() -> dict[str, tuple[bytes, str]]:
    static = resources.files(__package__) / "static"
    pages = {f"/{f.name}": (f.read_bytes(), _TYPES[ext])
             for f in static.iterdir() for ext in _TYPES if f.name.endswith(ext)}
    pages["/"] = pages["/index.html"]
    return pages


class WebView:
    """Serves the page and the latest snapshot until closed.

    Binding happens in the constructor, so a taken or unknown address fails here (OSError),
    before the monitor opens anything else."""

    def __init__(self, host: str, port: int) -> None:
        self._pages = _static_pages()
        self._snapshot = b"{}"
        view = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (http.server's name)
                path = self.path.split("?", 1)[0]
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
                self.end_headers()
                self.wfile.write(body)

            def end_headers(self) -> None:  # on every response, errors included
                self.send_header("Content-Security-Policy", CSP)
                self.send_header("X-Content-Type-Options", "nosniff")
                super().end_headers()

            def log_message(self, format: str, *args: Any) -> None:  # quiet: the table owns stdout
                pass

        self._server = ThreadingHTTPServer((host, port), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, name="monitor-web",
                                        daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}/"

    def publish(self, snapshot: dict[str, Any]) -> None:
        self._snapshot = json.dumps(snapshot, separators=(",", ":")).encode()

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join()
