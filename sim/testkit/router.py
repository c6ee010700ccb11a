"""``ZenohRouter``: a Zenoh router on a free loopback port, in a child process.

Companions (``[zenoh] connect = [router.endpoint]``) and the test's own sessions
(``zenoh.open`` with ``connect/endpoints`` set to it) meet there, as on a real fleet. The
router runs as ``python -m sim.testkit.router PORT``: its own process, so the test process
forks its companions before or after without caring about Zenoh's fork rule, and it stops
with the test (or by itself when the test process dies).
"""

from __future__ import annotations

import asyncio
import logging
import sys
import tempfile
from pathlib import Path

from sim.ports import free_tcp_port

from .process import ChildError, ChildProcess, Service

__all__ = ["ZenohRouter", "main"]

BIND_ATTEMPTS = 3


class ZenohRouter(Service):
    """A router listening on ``tcp/127.0.0.1:<free port>``; ``endpoint`` is what to connect to."""

    def __init__(self, log_dir: str | Path | None = None) -> None:
        self._log_dir = Path(log_dir) if log_dir is not None else None
        self._control: ChildProcess | None = None
        self.port: int | None = None

    @property
    def endpoint(self) -> str:
        """``tcp/127.0.0.1:PORT``, for ``connect/endpoints`` or a fleet file's ``[zenoh] connect``."""
        if self.port is None:
            raise RuntimeError("the router is not running: start() it or use it as a context manager")
        return f"tcp/127.0.0.1:{self.port}"

    @property
    def pid(self) -> int | None:
        return None if self._control is None else self._control.pid

    def start(self, timeout_s: float = 20.0) -> str:
        """Start the router; returns its endpoint once it listens."""
        log_dir = self._log_dir or Path(tempfile.mkdtemp(prefix="zenoh-router-"))
        error: ChildError | None = None
        for _ in range(BIND_ATTEMPTS):
            port = free_tcp_port()
            control = ChildProcess("zenoh router", "sim.testkit.router", [str(port)],
                                   log_dir / "zenoh-router.log")
            try:
                control.start(timeout_s)
            except ChildError as exc:
                error = exc
                continue
            self._control, self.port = control, port
            return self.endpoint
        raise ChildError(f"the Zenoh router did not start after {BIND_ATTEMPTS} attempts: {error}")

    def stop(self) -> None:
        control, self._control = self._control, None
        self.port = None
        if control is not None:
            control.stop()


def _no_requests(request: dict[str, object]) -> None:
    raise ValueError("the router takes no requests")


def main(argv: list[str] | None = None) -> int:
    """Child side: listen on 127.0.0.1:PORT until stdin closes or SIGTERM."""
    import zenoh

    from companion.bus import zenoh_config
    from companion.config import ZenohSettings

    from .child import reply_line, serve

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    args = sys.argv[1:] if argv is None else argv
    endpoint = f"tcp/127.0.0.1:{int(args[0])}"
    try:
        session = zenoh.open(zenoh_config(ZenohSettings(listen=[endpoint]), mode="router"))
    except zenoh.ZError as exc:
        reply_line({"error": f"cannot listen on {endpoint}: {exc}"})
        return 2
    try:
        asyncio.run(serve({"endpoint": endpoint}, _no_requests))
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
