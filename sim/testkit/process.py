"""A helper child process driven over its stdin/stdout with one JSON object per line.

Why a child process and pipes: the emulator and the router then never share the test's GIL
or event loop with the user's MAVSDK code, and teardown cannot be forgotten. The child
watches its stdin: when the parent exits in any way (a failed test, Ctrl-C, even SIGKILL of
pytest), the pipe closes and the child stops itself. Explicit :meth:`ChildProcess.stop`
closes stdin, then signals the child's own process group (SIGTERM, then SIGKILL).

The child's first stdout line is ``{"ready": {...}}`` (or ``{"error": "..."}``); every later
request ``{"id": n, ...}`` gets exactly one reply ``{"id": n, "ok": true, "result": ...}`` or
``{"id": n, "ok": false, "error": "..."}``. Its stderr goes to a log file, quoted in errors.
"""

from __future__ import annotations

import asyncio
import json
import os
import selectors
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import Any, Self

__all__ = ["ChildError", "ChildProcess", "RequestRefused", "Service"]

STOP_GRACE_S = 5.0


class ChildError(RuntimeError):
    """The child did not start, died, or refused a request (the message says which and why)."""


class RequestRefused(ChildError, ValueError):
    """The child refused a request's arguments (also a ValueError: catch either)."""


class ChildProcess:
    """One ``python -m MODULE ARGS`` child with a line-JSON control pipe."""

    def __init__(self, name: str, module: str, args: list[str], log_path: Path) -> None:
        self.name = name
        self.log_path = log_path
        self._argv = [sys.executable, "-m", module, *args]
        self._proc: subprocess.Popen[bytes] | None = None
        self._buffer = b""
        self._next_id = 0
        self._lock = threading.Lock()  # one request at a time, from any thread

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def start(self, timeout_s: float = 20.0) -> dict[str, Any]:
        """Spawn the child and wait for its ready line; returns what it reported."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "ab") as log:
            self._proc = subprocess.Popen(self._argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          stderr=log, start_new_session=True)
        os.set_blocking(self._proc.stdout.fileno(), False)  # type: ignore[union-attr]
        try:
            line = self._read_line(timeout_s)
        except ChildError:
            self.stop()
            raise
        if "ready" not in line:
            self.stop()
            raise ChildError(f"{self.name} did not start: {line.get('error', line)}{self._log_tail()}")
        return line["ready"]

    def request(self, timeout_s: float = 5.0, **fields: Any) -> Any:
        """Send one request and return its result; RequestRefused if refused, ChildError if the
        child is dead or silent."""
        with self._lock:
            proc = self._proc
            if proc is None or proc.poll() is not None:
                raise ChildError(f"{self.name} is not running{self._log_tail()}")
            self._next_id += 1
            request_id = self._next_id
            try:
                proc.stdin.write(json.dumps({"id": request_id, **fields}).encode() + b"\n")  # type: ignore[union-attr]
                proc.stdin.flush()  # type: ignore[union-attr]
            except (BrokenPipeError, OSError) as exc:
                raise ChildError(f"{self.name} is not reachable: {exc}{self._log_tail()}") from None
            reply = self._read_line(timeout_s)
        if reply.get("id") != request_id:
            raise ChildError(f"{self.name} answered out of turn: {reply}")
        if not reply.get("ok"):
            raise RequestRefused(f"{self.name}: {reply.get('error', 'refused')}")
        return reply.get("result")

    def stop(self) -> int | None:
        """Close stdin (the child stops itself), then SIGTERM/SIGKILL its group; the exit code."""
        proc, self._proc = self._proc, None
        if proc is None:
            return None
        try:
            proc.stdin.close()  # type: ignore[union-attr]
        except OSError:
            pass
        try:
            return proc.wait(STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            pass
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                return proc.wait(STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                continue
        return proc.wait()
    # ---- internals -----------------------------------------------------------------------
    def _read_line(self, timeout_s: float) -> dict[str, Any]:
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            while b"\n" not in self._buffer:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ChildError(f"{self.name} did not answer within {timeout_s} s{self._log_tail()}")
                if not sel.select(left):
                    continue
                chunk = proc.stdout.read()
                if chunk == b"":
                    proc.wait()
                    raise ChildError(f"{self.name} exited (code {proc.returncode}){self._log_tail()}")
                self._buffer += chunk or b""
        line, self._buffer = self._buffer.split(b"\n", 1)
        try:
            return json.loads(line)
        except ValueError:
            raise ChildError(f"{self.name} wrote a line that is not JSON: {line[:200]!r}") from None

    def _log_tail(self, lines: int = 15) -> str:
        try:
            tail = self.log_path.read_text(errors="replace").splitlines()[-lines:]
        except OSError:
            return ""
        return f"\n--- last lines of {self.log_path} ---\n" + "\n".join(tail) if tail else ""


class Service:
    """``with`` / ``async with`` for something with blocking ``start()`` and ``stop()``; the
    async forms run them in a worker thread, so the caller's event loop keeps running."""

    def start(self) -> object:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    async def __aenter__(self) -> Self:
        await asyncio.to_thread(self.start)
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        await asyncio.to_thread(self.stop)
