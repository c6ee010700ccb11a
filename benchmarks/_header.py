"""The header and footer a benchmark prints around its output, so that a kept output names its
own command, machine and commit (``docs/hooks/results.py`` reads them into docs/results.md).

A benchmark calls :func:`start` first and :meth:`Run.finish` last::

    run = _header.start()
    ...  # the benchmark's own output
    run.finish()

which print, as comment lines of the output::

    # run: {"command": "...", "commit": "abc1234", "dirty": true, "utc": "...", "cores": 2, ...}
    # run end: {"wall_s": 12.3, "steal_pct": 0.0, "load": [...]}

Why steal: this project measures on shared VMs, where the hypervisor takes CPU time from the
guest under load; a figure measured at 12 % stolen is not the machine's speed. It is the share
of ``/proc/stat``'s CPU time that was stolen between the header and the footer (none where
``/proc/stat`` does not exist).
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

__all__ = ["HEADER", "FOOTER", "Run", "start"]

#: The prefixes ``docs/hooks/results.py`` looks for; a JSON object follows each.
HEADER = "# run: "
FOOTER = "# run end: "
ROOT = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()


def _cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _cpu_times() -> tuple[int, int] | None:
    """(all jiffies, stolen jiffies) of the machine since boot, from ``/proc/stat``."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except (OSError, IndexError):
        return None
    values = [int(v) for v in fields[:8]]
    return sum(values), values[7] if len(values) > 7 else 0


def _in_tree(path: str) -> str:
    """``path`` relative to the checkout where it is in it (``.venv/bin/python``)."""
    try:
        return str(Path(path).absolute().relative_to(ROOT))
    except ValueError:
        return path


def _command() -> str:
    """The command as it can be run again from the checkout: the interpreter, the script and
    its arguments, after ``PYTHONPATH`` where one is set."""
    words = [_in_tree(sys.executable), _in_tree(sys.argv[0]), *sys.argv[1:]]
    env = [f"PYTHONPATH={os.environ['PYTHONPATH']}"] if os.environ.get("PYTHONPATH") else []
    return " ".join(env + [shlex.join(words)])


@dataclass
class Run:
    """One benchmark run between its header and footer."""

    out: TextIO
    started_s: float
    cpu_at_start: tuple[int, int] | None

    def finish(self, **extra: Any) -> None:
        """Print the footer: wall time, the share of CPU stolen since the header, the load."""
        end = _cpu_times()
        steal: float | None = None
        if end is not None and self.cpu_at_start is not None and end[0] > self.cpu_at_start[0]:
            steal = round(100.0 * (end[1] - self.cpu_at_start[1])
                          / (end[0] - self.cpu_at_start[0]), 1)
        footer = {"wall_s": round(time.monotonic() - self.started_s, 1), "steal_pct": steal,
                  "load": [round(x, 2) for x in os.getloadavg()], **extra}
        print(FOOTER + json.dumps(footer), file=self.out, flush=True)


def start(out: TextIO | None = None) -> Run:
    """Print the header (command, commit, whether the tree had uncommitted changes, UTC time,
    cores, CPU model, load) and return the run whose :meth:`Run.finish` prints the footer."""
    stream = out if out is not None else sys.stdout
    status = _git("status", "--porcelain", "--untracked-files=no")
    header = {
        "command": _command(),
        "commit": _git("rev-parse", "--short", "HEAD"),
        "dirty": None if status is None else bool(status),
        "utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "cores": os.cpu_count(),
        "cpu": _cpu_model(),
        "load": [round(x, 2) for x in os.getloadavg()],
    }
    print(HEADER + json.dumps(header), file=stream, flush=True)
    return Run(stream, time.monotonic(), _cpu_times())
