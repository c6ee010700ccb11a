"""The lifeline tells a child why it was stopped: its parent's end closing without a word (the
parent died: SIGKILL) reads as death; an announced stop, an open line (someone else's signal)
or no lifeline do not. The full flight is ``test_runner_faults.py``."""

from __future__ import annotations

import subprocess
import sys

import pytest

from sim.tether import Lifeline

CHILD = "from sim.tether import parent_died; print(parent_died({wait}))"


def _child(line: Lifeline | None, wait_s: float) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", CHILD.format(wait=wait_s)], text=True,
                            stdout=subprocess.PIPE, pass_fds=(line.read_fd,) if line else (),
                            env=line.env() if line else None)
    if line is not None:
        line.started()
    return proc


@pytest.mark.parametrize("parent", ["dies", "announces the stop", "lives on"])
def test_the_child_tells_a_dead_parent_from_a_deliberate_or_foreign_stop(parent):
    line = Lifeline()
    child = _child(line, 10.0 if parent != "lives on" else 0.5)
    if parent == "announces the stop":
        line.announce_stop()
    if parent != "lives on":
        line.close()  # what the kernel does for a parent killed outright
    out, _ = child.communicate(timeout=30)
    assert out.strip() == str(parent == "dies")
    if parent == "lives on":
        line.close()


def test_without_a_lifeline_nothing_is_a_death():
    out, _ = _child(None, 0.1).communicate(timeout=30)
    assert out.strip() == "False"
