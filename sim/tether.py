"""Children that die with their parent: ``python -m sim.tether PARENT_PID -- ARGV...``.

``fleet-sim run`` starts every process of a flight (router, emulator, companions, mission
control) through this wrapper. It asks the kernel (``prctl(PR_SET_PDEATHSIG, SIGTERM)``) to
send SIGTERM when the process that started it dies, for any reason including SIGKILL, then
``exec``s the real command, which keeps the setting. SIGTERM is the clean stop everywhere: a
companion stops offboard (PX4 holds), mission control writes its summary with the reason, the
emulator and the router exit. So a runner that dies leaves no orphans flying.

Why a wrapper and not ``preexec_fn``: the runner holds a Zenoh session whose threads may hold
locks at ``fork``; Python code between ``fork`` and ``exec`` could deadlock on them. Here the
``prctl`` runs after a clean ``exec``. If the parent died before the ``prctl`` took effect,
the parent pid differs and the wrapper exits at once. Linux only (``prctl``); elsewhere the
command runs untethered and says so.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

__all__ = ["tethered", "main", "parent_gone", "TETHER_ENV"]

PR_SET_PDEATHSIG = 1
#: Set for the command: the pid it is tethered to, for :func:`parent_gone` (a second guard for
#: processes with a loop of their own: measured once, a router outlived its SIGKILLed runner).
TETHER_ENV = "FLEET_SIM_TETHER_PID"


def parent_gone() -> bool:
    """True when this process was started tethered and its parent is no longer its parent."""
    pid = os.environ.get(TETHER_ENV)
    return pid is not None and os.getppid() != int(pid)


def tethered(argv: list[str], parent_pid: int | None = None) -> list[str]:
    """``argv`` wrapped so that it gets SIGTERM when ``parent_pid`` (default: us) dies."""
    return [sys.executable, "-m", "sim.tether", str(parent_pid or os.getpid()), "--", *argv]


def main(args: list[str]) -> int:
    if len(args) < 3 or args[1] != "--":
        print("usage: python -m sim.tether PARENT_PID -- COMMAND [ARG...]", file=sys.stderr)
        return 2
    parent_pid, argv = int(args[0]), args[2:]
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    except (OSError, AttributeError) as exc:
        print(f"sim.tether: {exc}; {argv[0]} will outlive its parent", file=sys.stderr)
    if os.getppid() != parent_pid:
        return 0  # the parent is already gone: nothing to run for
    os.environ[TETHER_ENV] = str(parent_pid)
    os.execvp(argv[0], argv)
    return 127  # not reached


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
