"""A companion exits on its own even when a MAVSDK call is stuck in an executor thread (a
vehicle that vanished mid-command): asyncio.run would wait for that thread for good."""

from __future__ import annotations

import subprocess
import sys
import time

SCRIPT = r"""
import asyncio, threading, logging
from companion import cli
from companion.logs import setup

async def main():
    loop = asyncio.get_running_loop()
    loop.run_in_executor(None, threading.Event().wait)  # blocks forever, as a stuck MAVSDK call
    await asyncio.sleep(0.1)
    return 0

cli.EXIT_GRACE_S = 0.5
raise SystemExit(cli._fly(main(), setup("companion.test")))
"""


def test_a_stuck_executor_thread_does_not_hold_the_exit() -> None:
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                          timeout=30)
    assert done.returncode == 0, done.stderr
    assert time.monotonic() - start < 15.0
    assert '"event": "exit_forced"' in done.stderr and "companion-mavsdk" in done.stderr
