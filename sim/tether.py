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

The kernel's SIGTERM looks like any other, so a child that must say why it stopped (mission
control, in the summary) also gets a *lifeline* (:class:`Lifeline`): a pipe whose write end
only the parent holds. A parent that stops the child on purpose writes :data:`STOP_WORD` first;
a parent that dies, by SIGKILL too, has the kernel close its end once its last thread is gone,
and the child reads end-of-file (:func:`parent_died`). ``getppid()`` alone cannot tell: the
kernel sends the death signal when the thread that started the child exits, possibly while the
parent's other threads (and so the parent's pid) still live.
"""

from __future__ import annotations

import ctypes
import os
import select
import signal
import sys

__all__ = ["LIFELINE_ENV", "Lifeline", "STOP_WORD", "TETHER_ENV", "main", "parent_died",
           "parent_gone", "tethered"]

PR_SET_PDEATHSIG = 1
#: Set for the command: the pid it is tethered to, for :func:`parent_gone` (a second guard for
#: processes with a loop of their own: measured once, a router outlived its SIGKILLed runner).
TETHER_ENV = "FLEET_SIM_TETHER_PID"


#: Set for a child given a lifeline: the file descriptor of the pipe's read end.
LIFELINE_ENV = "FLEET_SIM_LIFELINE_FD"
#: What a parent writes on the lifeline before it stops the child on purpose.
STOP_WORD = b"stop\n"


class Lifeline:
    """The parent's side of one child's lifeline: pass :attr:`read_fd` to the child (``pass_fds``
    and :meth:`env`), keep the write end; :meth:`announce_stop` before a deliberate stop."""

    def __init__(self) -> None:
        self.read_fd, self._write_fd = os.pipe()  # neither inherited by other children
        os.set_inheritable(self.read_fd, True)

    def env(self) -> dict[str, str]:
        return {**os.environ, LIFELINE_ENV: str(self.read_fd)}

    def started(self) -> None:
        """The child has its copy of the read end: close ours."""
        os.close(self.read_fd)

    def announce_stop(self) -> None:
        try:
            os.write(self._write_fd, STOP_WORD)
        except OSError:  # the child is gone already
            pass

    def close(self) -> None:
        os.close(self._write_fd)


def parent_died(wait_s: float) -> bool:
    """After a stop signal: True when the lifeline ended (end-of-file) within ``wait_s`` with
    no stop announced, i.e. the parent died without stopping us (killed); False when the
    parent announced the stop, when the lifeline stays open (someone else's signal), or when
    there is no lifeline."""
    fd = os.environ.get(LIFELINE_ENV)
    if fd is None:
        return False
    try:
        ready, _, _ = select.select([int(fd)], [], [], wait_s)
        return bool(ready) and os.read(int(fd), len(STOP_WORD)) == b""
    except (OSError, ValueError):
        return False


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
