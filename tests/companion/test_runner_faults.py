"""The runner is not a single point of failure: SIGTERM, SIGHUP and SIGKILL to ``fleet-sim run``
leave no process of the flight behind and still give a summary that says why the flight
ended; mission control without ready vehicles writes its outputs with the reason.
~70 s of wall time (two flights cut short after their go, one mission without vehicles)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import pytest

from sim.ports import free_tcp_port

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "config" / "scenarios" / "short_keeping.toml"
pytestmark = pytest.mark.timeout(240)


def _flight_processes(out: Path) -> list[str]:
    """Command lines of live processes that belong to the flight in ``out``."""
    marks = [str(out)]
    fleet = out / "fleet.toml"
    if fleet.exists():
        marks += msgspec.toml.decode(fleet.read_bytes())["zenoh"]["connect"]
    found = []
    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if any(m in cmd for m in marks) and " -m pytest" not in cmd:
            found.append(f"{proc.name}: {cmd}")
    return found


def _fly_until_go(out: Path) -> subprocess.Popen[bytes]:
    runner = subprocess.Popen([sys.executable, "-m", "sim.cli", "run", str(SHORT), "--out",
                               str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    log = out / "logs" / "mission.log"
    while not (log.exists() and b"mission_go" in log.read_bytes()):
        assert runner.poll() is None and time.time() < deadline, "no mission go"
        time.sleep(0.2)
    time.sleep(3.0)  # flying
    return runner


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_stopped_or_killed_runner_leaves_no_orphans_and_a_summary_with_the_reason(tmp_path, sig):
    out = tmp_path / "flight"
    runner = _fly_until_go(out)
    try:
        # router, emulator, 5 companions, mission control, the runner itself
        assert len(_flight_processes(out)) == 9, _flight_processes(out)
        runner.send_signal(sig)
        runner.wait(timeout=90)
        deadline = time.time() + 60  # after SIGKILL the children get SIGTERM from the kernel
        while _flight_processes(out) and time.time() < deadline:
            time.sleep(0.2)
        assert not _flight_processes(out), _flight_processes(out)
    finally:
        if runner.poll() is None:
            runner.send_signal(signal.SIGINT)
            runner.wait(timeout=90)
    summary = json.loads((out / "summary.json").read_text())
    live = json.loads((out / "live.json").read_text())
    assert not summary["all_arrived"]  # cut short: nobody arrived, and it says why
    assert summary["faults"] == live["faults"]
    if sig == signal.SIGTERM:  # the runner cleaned up itself and recorded every exit code
        assert any("stopped by SIGTERM" in f for f in summary["faults"]), summary["faults"]
        assert runner.returncode == 1
        assert all(live["exit_codes"][f"companion_{i}"] == 0 for i in range(5)), live
        assert any("runner stopped by SIGTERM" in f for f in summary["faults"])
    else:  # the kernel's SIGTERM (the tether) is told apart by the runner's lifeline ending
        assert not any("stopped by SIGTERM" in f for f in summary["faults"]), summary["faults"]
        assert any("stopped by the runner's death (killed" in f for f in summary["faults"]), \
            summary["faults"]
        assert live["exit_codes"] == {"mission": 1}, live  # the only one anyone waited for
    for i in range(5):  # every companion stopped offboard (PX4 holds) before exiting
        assert '"offboard_stop"' in (out / "logs" / f"companion_{i}.log").read_text()


def test_mission_control_without_ready_vehicles_writes_its_outputs_with_the_reason(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = subprocess.Popen([sys.executable, "-m", "sim.cli", "router", "--listen", endpoint,
                               "--insecure"],
                              stderr=subprocess.PIPE)
    try:
        proc = subprocess.run([sys.executable, "-m", "sim.cli", "mission", str(SHORT), "--insecure",
                               "--connect", endpoint, "--out", str(tmp_path), "--fleet", "nobody_here",
                               "--ready-timeout-s", "2"], capture_output=True, text=True,
                              timeout=60)
    finally:
        router.send_signal(signal.SIGHUP)
        assert router.wait(timeout=10) == 0  # SIGHUP is a clean stop too
    assert proc.returncode == 1, proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    live = json.loads((tmp_path / "live.json").read_text())
    assert summary["unready"] == live["unready"] == [0, 1, 2, 3, 4]
    assert "not every vehicle ready within 2 s: 0 never heard" in summary["faults"][0]
    assert not summary["all_arrived"] and summary["collisions"] == 0
    assert (tmp_path / "flight.mcap").stat().st_size > 0


class _SignalledInsideSet(threading.Event):
    """An Event whose ``set`` receives another stop signal while it holds the Event's lock."""

    def set(self) -> None:
        with self._cond:  # type: ignore[attr-defined]
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.01)  # the handler runs here, in this thread, inside the lock
            self._flag = True  # type: ignore[attr-defined]
            self._cond.notify_all()  # type: ignore[attr-defined]


@pytest.mark.timeout(20)
def test_two_stop_signals_at_once_stop_once_and_never_deadlock() -> None:
    from sim.router import STOP_SIGNALS, set_on_signals

    old = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    stop, noted = _SignalledInsideSet(), []
    try:
        set_on_signals(stop, noted.append)
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(5.0)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    assert noted == [signal.SIGTERM]
