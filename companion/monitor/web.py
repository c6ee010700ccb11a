"""The browser view: a static page (shipped in ``static/``, no CDN) polling ``/api/snapshot``.

Served by the stdlib's threading HTTP server on its own thread. The asyncio side publishes
each new snapshot as ready-encoded JSON bytes (one reference swap), so a request never waits
for the loop and the loop never waits for a slow browser.
"""

from __future__ import annotations

import json
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

_FILES = {"/": ("index.html", "text/html; charset=utf-8"),
          "/monitor.js": ("monitor.js", "text/javascript; charset=utf-8"),
          "/monitor.css": ("monitor.css", "text/css; charset=utf-8")}


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (port 0: any free port)."""
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


class WebView:
    """Serves the page and the latest snapshot until closed."""

    def __init__(self, host: str, port: int) -> None:
        static = resources.files(__package__) / "static"
        self._pages = {path: (static.joinpath(name).read_bytes(), kind)
                       for path, (name, kind) in _FILES.items()}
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
