"""Benchmark: what one real PX4 SITL instance costs, idle and flying, and how many PX4 +
companion pairs fit on this 2-core machine at 20 Hz (issue 26, item 6).

Run:
  .venv/bin/python benchmarks/bench_px4_cpu.py idle N [--param NAME=VALUE ...] [--window-s 20]
  .venv/bin/python benchmarks/bench_px4_cpu.py flight SCENARIO|N [--param NAME=VALUE ...]

``idle``: N instances on the ground (the first free instance numbers), 5 s after all are ready,
then each PX4 process's CPU time (``/proc/PID/stat`` utime + stime, all its threads) over the
window, in % of one core. ``flight``: ``fleet-sim run --px4-sitl`` of a scenario (or
``bench_fleet.py``'s line abreast of N), sampled per process kind as ``bench_fleet_cpu.py``
does, in the window t = 1-20 s after the go, with the ticks taken and latency.

Both print the machine's whole busy CPU and what the rest of the machine (other users'
processes) took in the same window: on a shared machine that load changes every minute, so
read a per-instance figure with the load beside it. The PX4 folder: ``$PX4_SITL_DIR``, else
``../shared/px4-sitl``.

PX4 SITL runs in lockstep: starved of CPU, its simulated time runs slower than the wall clock
and it then uses less CPU than it would at 1x. ``idle`` therefore also prints the rate of the
first instance's clock (``time_boot_ms`` over the window against the wall clock); a per-instance
figure is the cost at 1x only where that rate is near 1.
"""

from __future__ import annotations

import argparse
import os
import socket
import tempfile
import threading
import time
from pathlib import Path

import bench_fleet_cpu
from bench_fleet import Steal, line_abreast

from companion.scenario import load_scenario
from sim.px4sitl import PX4_SITL_ENV, Px4Fleet, find_px4_sitl, free_instances
from sim.runner import LiveRun, RunOptions

TICKS_S = os.sysconf("SC_CLK_TCK")
ROOT = Path(__file__).resolve().parents[1]
SETTLE_S = 5.0
FLYING_S = (1.0, 20.0)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_S


class MachineBusy:
    """The whole machine's busy CPU (all cores, % of one core) between start and ``read``."""

    def __init__(self) -> None:
        self.start, self.t0 = self._read(), time.time()

    @staticmethod
    def _read() -> list[int]:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]

    def percent(self) -> float:
        end = self._read()
        delta = [b - a for a, b in zip(self.start, end)]
        idle = delta[3] + delta[4]  # idle + iowait
        cores = os.cpu_count() or 1
        return 100.0 * cores * (sum(delta) - idle) / max(sum(delta), 1)


def _boot_clock(port: int, timeout_s: float = 3.0) -> tuple[float, float] | None:
    """(wall s, PX4's time_boot_ms / 1000) from one message on PX4's API port ``port``, heard
    for a moment only (listening all along would cost this process CPU in the window)."""
    from pymavlink.dialects.v20 import common as mavlink2

    parser = mavlink2.MAVLink(None)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("0.0.0.0", port))
        sock.settimeout(timeout_s)
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            try:
                data = sock.recv(65535)
            except TimeoutError:
                return None
            wall = time.time()
            try:
                msgs = parser.parse_buffer(data) or []
            except mavlink2.MAVError:
                continue
            for msg in msgs:
                boot_ms = getattr(msg, "time_boot_ms", None)
                if boot_ms:
                    return wall, boot_ms / 1000.0
    return None


def _params(pairs: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for pair in pairs:
        name, _, value = pair.partition("=")
        out[name] = float(value)
    return out


def _sitl() -> Path:
    return find_px4_sitl(os.environ.get(PX4_SITL_ENV) or ROOT.parent / "shared" / "px4-sitl")


def idle(n: int, params: dict[str, float], window_s: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        fleet = Px4Fleet(_sitl(), instances=free_instances(n), workdir=Path(tmp), params=params)
        with fleet:
            time.sleep(SETTLE_S)
            pids = [p.pid for p in fleet]
            clock0 = _boot_clock(fleet[0].api_port)
            before = {pid: _cpu_s(pid) for pid in pids}  # type: ignore[arg-type]
            busy, steal, t0 = MachineBusy(), Steal(), time.time()
            time.sleep(window_s)
            dt = time.time() - t0
            per = [100.0 * (_cpu_s(pid) - before[pid]) / dt for pid in pids]  # type: ignore[arg-type]
            machine, stolen = busy.percent(), steal.percent()
            clock1 = _boot_clock(fleet[0].api_port)
    ours = sum(per)
    rate = "-" if clock0 is None or clock1 is None else \
        f"{(clock1[1] - clock0[1]) / (clock1[0] - clock0[0]):.3f}"
    print(f"idle, N = {n}, params {params or 'none'}, window {dt:.1f} s: per PX4 instance "
          f"mean {ours / n:.1f} % of a core (min {min(per):.1f}, max {max(per):.1f}), all "
          f"{ours:.1f} %; machine busy {machine:.0f} % of 200 %, others {machine - ours:.0f} %, "
          f"load {os.getloadavg()[0]:.2f}, steal {'-' if stolen is None else f'{stolen:.0f} %'}, "
          f"PX4's clock (lockstep sim time) at {rate} x the wall clock")


def _kind(cmdline: str) -> str | None:
    return "px4" if "bin/px4 " in cmdline else _base_kind(cmdline)


_base_kind = bench_fleet_cpu._kind
bench_fleet_cpu._kind = _kind  # the sampler then tells PX4 processes apart too


def flight(what: str, params: dict[str, float], out: str | None) -> None:
    scenario = line_abreast(int(what)) if what.isdigit() else load_scenario(what)
    with tempfile.TemporaryDirectory() as tmp:
        run = LiveRun(scenario, Path(out or tmp), RunOptions(px4_sitl=_sitl(),
                                                              emulator_params=params))
        sampler = bench_fleet_cpu.Sampler(run, 0.0, Path(tmp) / "unused")
        sampler.start()
        machine: dict[str, float] = {}

        def machine_window() -> None:  # the machine's busy CPU over the same window
            while run.t0_s is None and sampler.is_alive() and not sampler.stop.is_set():
                time.sleep(0.1)
            if run.t0_s is None:
                return
            time.sleep(max(0.0, run.t0_s + FLYING_S[0] - time.time()))
            busy = MachineBusy()
            time.sleep(FLYING_S[1] - FLYING_S[0])
            machine["busy"] = busy.percent()

        watcher = threading.Thread(target=machine_window, daemon=True)
        watcher.start()
        steal = Steal()
        result = run.run()
        stolen = steal.percent()
        sampler.stop.set()
        watcher.join(1.0)
    live = result["live"]
    taken = live["decisions"] / live["decisions_expected"] if live.get("decisions_expected") else 0
    print(f"flight {scenario.name} on real PX4, N = {len(run.ids)} flown of "
          f"{len(scenario.vehicles)}, params "
          f"{params or 'none'}: ticks taken {taken:.1%}, latency median "
          f"{live.get('latency_ms', {}).get('median')} / p99 {live.get('latency_ms', {}).get('p99')} "
          f"ms, collisions {result.get('collisions')}, arrived {result.get('all_arrived')}, min "
          f"separation {result.get('min_separation_m')}, faults {result.get('faults')}, steal "
          f"{'-' if stolen is None else f'{stolen:.0f} %'}")
    if run.t0_s is None:
        print("no mission go: no flying window")
        return
    go = run.t0_s
    window = sampler.window(go + FLYING_S[0], go + FLYING_S[1])
    ours = sum(pct for pct, _ in window.values())
    print(f"{'kind':10s} {'n':>3s} {'CPU % total':>11s} {'% per process':>13s}  "
          f"(t = {FLYING_S[0]:g}-{FLYING_S[1]:g} s)")
    for kind, (pct, n) in sorted(window.items()):
        print(f"{kind:10s} {n:3d} {pct:11.1f} {pct / n:13.1f}")
    if "busy" in machine:
        print(f"flight's processes {ours:.0f} % of 200 %; machine busy {machine['busy']:.0f} %, "
              f"others {machine['busy'] - ours:.0f} %, load {os.getloadavg()[0]:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mode", choices=("idle", "flight"))
    parser.add_argument("what", help="idle: N instances; flight: a scenario or N (line abreast)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--window-s", type=float, default=20.0)
    parser.add_argument("--out", help="flight: keep its outputs here")
    args = parser.parse_args()
    if args.mode == "idle":
        idle(int(args.what), _params(args.param), args.window_s)
    else:
        flight(args.what, _params(args.param), args.out)


if __name__ == "__main__":
    main()
