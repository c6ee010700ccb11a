"""``fly_scenario``: one whole live flight (router, emulator, companions, obstacles) as a call.

It is ``fleet-sim run``'s flight (:func:`sim.runner.run_live`), so a test judges exactly what
the command line would write: ``summary.json`` and ``live.json`` in ``out_dir``, returned
parsed. The runner stops every process it started before it returns or raises.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.scenario import Scenario, load_scenario
from sim.runner import RunOptions, run_live

__all__ = ["FlightResult", "fly_scenario"]


@dataclass(frozen=True)
class FlightResult:
    """A live flight's outputs: ``summary`` (summary.json), ``live`` (live.json), the folder."""

    summary: dict[str, Any]
    live: dict[str, Any]
    out_dir: Path

    @property
    def ok(self) -> bool:
        """No collision and every vehicle arrived (``fleet-sim run``'s exit code 0)."""
        return self.summary["collisions"] == 0 and bool(self.summary["all_arrived"])


def fly_scenario(scenario: str | Path | Scenario, out_dir: str | Path,
                 options: RunOptions | None = None) -> FlightResult:
    """Fly ``scenario`` (a TOML file or a loaded Scenario) live; outputs go to ``out_dir``."""
    loaded = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    out = Path(out_dir)
    run_live(loaded, out, options or RunOptions())
    summary = json.loads((out / "summary.json").read_text())
    live = json.loads((out / "live.json").read_text())
    return FlightResult(summary, live, out)
