"""The child side of :mod:`sim.testkit.process`: answer line-JSON requests on stdin/stdout.

The child runs until its stdin closes (the parent is gone or stops it) or it gets SIGTERM or
SIGINT. A handler that raises answers ``ok: false`` with the error, so a bad request from a
user's test is reported to that test and never stops the emulator. A handler may return an
awaitable (the reply waits for it: "done", not only "queued").
"""

from __future__ import annotations

import asyncio
import inspect
import json
import logging
import signal
import sys
from collections.abc import Callable
from typing import Any

__all__ = ["Handler", "reply_line", "serve"]

log = logging.getLogger("sim.testkit.child")
Handler = Callable[[dict[str, Any]], Any]


def reply_line(obj: dict[str, Any]) -> None:
    """One JSON line on stdout, flushed (stdout carries nothing else)."""
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


async def _answer(line: bytes, handler: Handler) -> dict[str, Any]:
    try:
        request = json.loads(line)
    except ValueError:
        return {"id": None, "ok": False, "error": f"not JSON: {line[:100]!r}"}
    if not isinstance(request, dict):
        return {"id": None, "ok": False, "error": "a request is a JSON object"}
    try:
        result = handler(request)
        if inspect.isawaitable(result):
            result = await result
        return {"id": request.get("id"), "ok": True, "result": result}
    except Exception as exc:  # reported to the caller, never fatal
        log.warning("request %s refused: %s", request, exc)
        return {"id": request.get("id"), "ok": False, "error": f"{type(exc).__name__}: {exc}"}


async def serve(ready: dict[str, Any], handler: Handler) -> None:
    """Report ``ready``, then answer requests until stdin closes or a stop signal arrives."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    reply_line({"ready": ready})

    async def requests() -> None:
        while line := await reader.readline():
            if line.strip():
                reply_line(await _answer(line, handler))

    reading = asyncio.create_task(requests())
    stopping = asyncio.create_task(stop.wait())
    await asyncio.wait({reading, stopping}, return_when=asyncio.FIRST_COMPLETED)
    for task in (reading, stopping):
        task.cancel()
