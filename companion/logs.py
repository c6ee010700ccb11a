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

__all__ = ["VEHICLE", "RateLimited", "event", "num", "setup"]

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


#: Beyond this magnitude a number is written in scientific notation (a fixed-point format of a
#: hostile 1e300 writes 300 digits into the log line).
FIXED_UP_TO = 1e12


def num(x: float, places: int = 2) -> str:
    """``x`` for a message: ``places`` decimals, or 3 significant digits when huge (and
    ``nan``/``inf`` as such). Numbers that come off the network go through this."""
    return f"{x:.{places}f}" if abs(x) < FIXED_UP_TO else f"{x:.3g}"


def event(logger: logging.Logger, name: str, level: int = logging.INFO, **fields: Any) -> None:
    logger.log(level, name, extra={"fields": fields})


class RateLimited:
    """Counts occurrences of an event and logs it at most once per ``interval_s``, each line
    with the exact total (``count``) and how many since the line before (``new``).

    Hits that arrive after a line and before the next interval are not lost: :meth:`poll`
    (called on a schedule, e.g. every control tick) logs them once the interval has passed,
    and :meth:`flush` (at shutdown) logs whatever is still untold, so the last line of an
    event always carries its true total."""

    def __init__(self, logger: logging.Logger, name: str, interval_s: float = 5.0) -> None:
        self.logger, self.name, self.interval_s = logger, name, interval_s
        self.count = 0
        self._told = 0
        self._last_log_s = -float("inf")
        self._fields: dict[str, Any] = {}

    def hit(self, n: int = 1, **fields: Any) -> None:
        """``n`` more occurrences (default one); ``fields``: about the latest."""
        self.count += n
        self._fields = fields
        self.poll()

    def poll(self) -> None:
        """Log the untold occurrences if the interval since the last line has passed."""
        now = time.monotonic()
        if self.count > self._told and now - self._last_log_s >= self.interval_s:
            self._last_log_s = now
            self._tell()

    def flush(self) -> None:
        """Log the untold occurrences now, whatever the interval (at shutdown)."""
        if self.count > self._told:
            self._last_log_s = time.monotonic()
            self._tell()

    def _tell(self) -> None:
        new, self._told = self.count - self._told, self.count
        event(self.logger, self.name, logging.WARNING, count=self.count, new=new, **self._fields)
