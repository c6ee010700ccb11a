"""Progress of long offline flights: a bar on a terminal, lines otherwise.

Why: a scenario of thousands of vehicles takes minutes per simulated second (every member
decides the whole formation: O(M²) per step), and one step of 20,000 vehicles can take longer
than a minute; silence looks like a hang. So off a terminal a line comes at every 10 % and,
between them, at least every :data:`HEARTBEAT_S` from a timer thread (the decision kernels
release the GIL), each with the elapsed time and an ETA from the steps done so far. Small
scenarios (the paper's take seconds) print nothing extra.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TextIO

from companion.scenario import Scenario

__all__ = ["HEARTBEAT_S", "LARGE_VEHICLE_STEPS", "ProgressLines", "progress_bar"]

#: Vehicles × steps above which a flight reports progress (the paper's: 5 × 1000).
LARGE_VEHICLE_STEPS = 20_000
#: Off a terminal, the longest silence between two progress lines.
HEARTBEAT_S = 10.0


def _duration(s: float) -> str:
    s = max(0.0, s)
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


class ProgressLines:
    """``progress(done, steps)`` as lines on ``out``: one per 10 % of the steps, and one at
    least every ``every_s`` while the flight runs (closed by :meth:`close`)."""

    def __init__(self, out: TextIO, every_s: float = HEARTBEAT_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.out, self.every_s, self.clock = out, every_s, clock
        self.start_s = clock()
        self._lock = threading.Lock()
        self._done, self._total = 0, 0
        self._next_tenth = 0
        self._last_line_s = self.start_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="offline-progress", daemon=True)
        self._thread.start()

    def __call__(self, done: int, total: int) -> None:
        with self._lock:
            self._done, self._total = done, total
            if done * 10 >= self._next_tenth * total:
                self._next_tenth = done * 10 // total + 1
                self._line()

    def line(self) -> str:
        """The progress now: step, share, elapsed time and ETA."""
        done, total = self._done, self._total
        elapsed_s = self.clock() - self.start_s
        share = 100 * done // total if total else 0
        if done >= total and total:
            eta = "done"
        elif done > 0:
            eta = f"ETA {_duration(elapsed_s / done * (total - done))}"
        else:
            eta = "ETA after the first step"
        return (f"fleet-sim offline: step {done}/{total} ({share} %), {_duration(elapsed_s)}, "
                f"{eta}")

    def _line(self) -> None:
        self._last_line_s = self.clock()
        print(self.line(), file=self.out, flush=True)

    def _beat(self) -> None:
        while not self._stop.wait(min(self.every_s, 1.0)):
            with self._lock:
                if self._total and self.clock() - self._last_line_s >= self.every_s:
                    self._line()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


@contextmanager
def progress_bar(scenario: Scenario, every_s: float = HEARTBEAT_S
                 ) -> Iterator[Callable[[int, int], None] | None]:
    """A ``progress(done, steps)`` callback for :func:`sim.offline.run_offline`, or None."""
    steps = round(scenario.scenario.duration_s / scenario.scenario.dt_s)
    vehicles = len(scenario.vehicles)
    if vehicles * steps <= LARGE_VEHICLE_STEPS:
        yield None
        return
    print(f"fleet-sim offline: {vehicles} vehicles, {len(scenario.obstacles)} obstacles, "
          f"{steps} steps: a large scenario; progress follows", file=sys.stderr, flush=True)
    if sys.stderr.isatty():
        from rich.progress import (
            BarColumn,
            Progress,
            TaskProgressColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        columns = (TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                   TextColumn("step {task.completed}/{task.total}"), TimeElapsedColumn(),
                   TextColumn("ETA"), TimeRemainingColumn())
        with Progress(*columns, transient=True) as bar:  # redrawn by rich's own thread
            task = bar.add_task("offline", total=steps)
            yield lambda done, total: bar.update(task, completed=done)
        return
    lines = ProgressLines(sys.stderr, every_s)
    try:
        yield lines
    finally:
        lines.close()
