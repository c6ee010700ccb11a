"""Structured logs: one JSON object per line on stderr, ``event`` says what, fields say why.

Why JSON lines: the runner and tests grep them, and a fleet's logs merge and filter cleanly.
A process that flies several vehicles (:mod:`companion.pack`) runs each vehicle's daemon in a
context with :data:`VEHICLE` set, so every line that daemon logs carries ``"vehicle": ID``.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from contextvars import ContextVar
from typing import Any

__all__ = ["VEHICLE", "RateLimited", "event", "setup"]

#: The vehicle whose daemon is running (None: a process-wide line); set per daemon task.
VEHICLE: ContextVar[int | None] = ContextVar("vehicle", default=None)


class _JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        fields = getattr(record, "fields", {})
        vehicle = VEHICLE.get()
        where = {} if vehicle is None else {"vehicle": vehicle}
        return json.dumps({"t": round(record.created, 3), "level": record.levelname.lower(),
                           "src": record.name, **where, "event": record.getMessage(), **fields},
                          default=str)


def setup(name: str, level: int = logging.INFO) -> logging.Logger:
    """Log JSON lines to stderr for this process; returns the process's logger."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_JsonFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    return logging.getLogger(name)


def event(logger: logging.Logger, name: str, level: int = logging.INFO, **fields: Any) -> None:
    logger.log(level, name, extra={"fields": fields})


class RateLimited:
    """Counts occurrences of an event and logs it at most once per ``interval_s``."""

    def __init__(self, logger: logging.Logger, name: str, interval_s: float = 5.0) -> None:
        self.logger, self.name, self.interval_s = logger, name, interval_s
        self.count = 0
        self._last_log_s = -float("inf")

    def hit(self, n: int = 1, **fields: Any) -> None:
        """``n`` more occurrences (default one)."""
        self.count += n
        now = time.monotonic()
        if now - self._last_log_s >= self.interval_s:
            self._last_log_s = now
            event(self.logger, self.name, logging.WARNING, count=self.count, **fields)
