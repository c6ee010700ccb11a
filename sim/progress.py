"""Progress of long offline flights: a bar on a terminal, a line per 10 % otherwise.

Why: a scenario of thousands of vehicles takes minutes per simulated second (every member
decides the whole formation: O(M²) per step); silence looks like a hang. Small scenarios (the
paper's take seconds) print nothing extra.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from companion.scenario import Scenario

__all__ = ["progress_bar", "LARGE_VEHICLE_STEPS"]

#: Vehicles × steps above which a flight reports progress (the paper's: 5 × 1000).
LARGE_VEHICLE_STEPS = 20_000


@contextmanager
def progress_bar(scenario: Scenario) -> Iterator[Callable[[int, int], None] | None]:
    """A ``progress(done, steps)`` callback for :func:`sim.offline.run_offline`, or None."""
    steps = round(scenario.scenario.duration_s / scenario.scenario.dt_s)
    vehicles = len(scenario.vehicles)
    if vehicles * steps <= LARGE_VEHICLE_STEPS:
        yield None
        return
    print(f"fleet-sim offline: {vehicles} vehicles, {len(scenario.obstacles)} obstacles, "
          f"{steps} steps: a large scenario; progress follows", file=sys.stderr, flush=True)
    if sys.stderr.isatty():
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task("offline", total=steps)
            yield lambda done, total: bar.update(task, completed=done)
        return
    start_s = time.monotonic()
    next_tenth = [0]

    def lines(done: int, total: int) -> None:
        if done * 10 >= next_tenth[0] * total:
            print(f"fleet-sim offline: step {done}/{total} ({100 * done // total} %), "
                  f"{time.monotonic() - start_s:.0f} s", file=sys.stderr, flush=True)
            next_tenth[0] = done * 10 // total + 1

    yield lines
