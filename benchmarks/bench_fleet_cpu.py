"""Benchmark: where a live fleet's CPU goes, per process kind (emulator, router, companion
processes, mission control, the runner itself), hovering at the start and flying.

Run: .venv/bin/python benchmarks/bench_fleet_cpu.py N [--vehicles-per-process K] [--insecure]

Flies ``bench_fleet.py``'s line abreast of N vehicles under ``fleet-sim run`` and samples every
descendant process's CPU time from /proc once a second. Printed per kind: the CPU used, in % of
one core (this machine has two), summed over the processes of that kind and per process, in two
windows: *flying* (scenario t = 1-15 s: the line crosses the obstacle) and *holding* (10 s
after the scenario's end: every vehicle arrived, holding its slot in formation and still
deciding every tick). "n" is how many processes of that kind were alive.

``--profile-s S`` also records the first companion process (with ``--solo``: the last solo
vehicle's) with py-spy for S seconds from
t = 2 s and prints where its samples went (MAVSDK, Zenoh and the bus, decoding, the decision,
logging, the asyncio loop, the rest), by the innermost frame of those groups in each stack;
the raw samples stay in ``OUT/companion_profile.txt`` (py-spy's raw format) with ``--out``.
Only samples of a thread holding the GIL count (``py-spy --gil``): without it, a thread
waiting for the GIL (Zenoh's callback thread, while the loop decides) is sampled as busy in
whatever call it waits in, which put 12 % of the samples on a thread that took 1.4 % of a
core.

``--solo K`` flies the first K vehicles each alone in its own companion process (the rest packed
by ``--vehicles-per-process``), so that one vehicle's own cost can be read with 31 neighbours
on the bus (``bench_fleet_cpu.py 32 --solo 2 --vehicles-per-process 16``): per solo process,
its CPU in % of one core, split into its main thread (the asyncio loop: the ticks, the bus
samples handed over, logging), its other threads named ``python`` (MAVSDK 4's C++ threads, which
also run the Python telemetry callbacks, and any executor thread; MAVSDK 4 links in-process,
there is no ``mavsdk_server``) and Zenoh's threads (``rx-``, ``tx-``, ``net-``, ``acc-``,
``app-``), with its decisions in the window and the CPU per decision. ``--before DIR`` runs the
first solo vehicle on the ``companion`` package under DIR (e.g. ``git archive OLD companion |
tar -x -C DIR``), the others on this checkout (or on the package under ``--after DIR``): a
before/after in one flight, under the same load.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import _header  # benchmarks/_header.py: the run's header and footer
import msgspec
import numpy as np
from bench_fleet import Steal, line_abreast

from sim.runner import LiveRun, RunOptions

TICKS_S = os.sysconf("SC_CLK_TCK")
#: The windows, in scenario time (the go is t = 0); holding follows the 20 s scenario.
FLYING_S, HOLDING_S, EXTRA_S = (1.0, 15.0), (21.0, 30.0), 10.0
#: Stack frames (file path parts) by what they are, most specific first.
GROUPS = [("decision", ("avoidance/", "plans.py", "fleetview.py")),
          ("decoding", ("schema.py", "msgspec")),
          ("logging", ("logging/", "logs.py")),
          ("zenoh/bus", ("zenoh", "bus.py", "buslink.py")),
          ("mavsdk", ("mavsdk",)),
          ("asyncio loop", ("asyncio/", "selectors.py", "threading.py", "concurrent/"))]


def _kind(cmdline: str) -> str | None:
    if "sim.emulator" in cmdline:
        return "emulator"
    if " router " in f" {cmdline} ":
        return "router"
    if "companion.cli" in cmdline:
        return "companion"
    if " mission " in f" {cmdline} ":
        return "mission"
    return None


def _descendants(root: int) -> list[int]:
    children: dict[int, list[int]] = defaultdict(list)
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            children[int(fields[1])].append(int(entry))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        for child in children.get(pid, []):
            out.append(child)
            todo.append(child)
    return out


def _sample() -> dict[int, tuple[str, float]]:
    """pid -> (kind, CPU seconds so far) for every classified descendant, and the runner."""
    result = {}
    me = os.getpid()
    for pid in [me, *_descendants(me)]:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kind = "runner" if pid == me else _kind(cmd)
        if kind is not None:
            result[pid] = (kind, (int(fields[11]) + int(fields[12])) / TICKS_S)
    return result


def _threads(pid: int) -> dict[str, float]:
    """Thread name -> CPU seconds so far, summed over the threads of that name."""
    out: dict[str, float] = defaultdict(float)
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return {}
    for tid in tasks:
        try:
            head, tail = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)
        except OSError:
            continue
        fields = tail.split()
        name = "".join(c if not c.isdigit() else "#" for c in head.split("(", 1)[1])
        out[name] += (int(fields[11]) + int(fields[12])) / TICKS_S
    return out


ZENOH_THREADS = ("rx-", "tx-", "net-", "acc-", "app-")


def _thread_split(pid: int) -> dict[int, tuple[str, float]]:
    """Thread id -> (kind, CPU seconds so far) of process ``pid``'s threads; kinds: its main
    thread, its Zenoh threads and the rest (MAVSDK's threads, executors): see the module's
    docstring."""
    out: dict[int, tuple[str, float]] = {}
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            head, tail = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)
        except OSError:
            continue
        fields, name = tail.split(), head.split("(", 1)[1]
        kind = ("main" if int(tid) == pid else
                "zenoh" if name.startswith(ZENOH_THREADS) else "mavsdk/other")
        out[int(tid)] = (kind, (int(fields[11]) + int(fields[12])) / TICKS_S)
    return out


def _solo_vehicle(pid: int) -> int | None:
    """The vehicle of a companion process flying one (``--vehicle V``), else None."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return None
    if "companion.cli" in argv and "--vehicle" in argv:
        return int(argv[argv.index("--vehicle") + 1])
    return None


class SoloRun(LiveRun):
    """``LiveRun`` with the first ``solo`` vehicles each in its own process, and the first of
    them on the code under ``before`` (None: this checkout's)."""

    def __init__(self, *args: object, solo: int = 0, before: Path | None = None,
                 after: Path | None = None, clock_check: bool = True) -> None:
        super().__init__(*args)  # type: ignore[arg-type]
        self.solo, self.before, self.after, self.clock_check = solo, before, after, clock_check

    def write_files(self) -> None:
        super().write_files()
        if not self.clock_check:  # [clock] max_offset_s = 0: "every host is synchronised"
            fleet = msgspec.toml.decode(self.fleet_file.read_bytes())
            fleet.setdefault("clock", {})["max_offset_s"] = 0.0
            self.fleet_file.write_bytes(msgspec.toml.encode(fleet))

    def companion_groups(self) -> dict[str, list[int]]:
        k, alone = self.opt.vehicles_per_process, self.ids[:self.solo]
        rest = self.ids[self.solo:]
        packs = [rest[i:i + k] for i in range(0, len(rest), k)]
        return {**{f"companion_{v}": [v] for v in alone},
                **{(f"companion_{p[0]}" if len(p) == 1 else f"companions_{p[0]}-{p[-1]}"): p
                   for p in packs}}

    def command(self, name: str, argv: list[str]) -> list[str]:
        first = self.before is not None and self.solo and name == f"companion_{self.ids[0]}"
        code = self.before if first else self.after if name.startswith("companion") else None
        if code is not None:
            # python -m puts the working directory first on sys.path: DIR's companion package
            return ["sh", "-c", 'cd "$0" && exec "$@"', str(code), *argv]
        return super().command(name, argv)


def _group(stack: str) -> str:
    for frame in reversed(stack.split(";")):
        for name, parts in GROUPS:
            if any(p in frame for p in parts):
                return name
    return "other"


class Sampler(threading.Thread):
    def __init__(self, run: LiveRun, profile_s: float, profile_file: Path) -> None:
        super().__init__(daemon=True)
        self.live, self.profile_s, self.profile_file = run, profile_s, profile_file
        self.samples: list[tuple[float, dict[int, tuple[str, float]]]] = []
        self.stop = threading.Event()
        self.profile: subprocess.Popen[bytes] | None = None
        #: (time, thread name -> CPU s) of the first companion process.
        self.threads: list[tuple[float, dict[str, float]]] = []
        #: vehicle -> [(time, thread kind -> CPU s)] of each process flying one vehicle.
        self.solo: dict[int, list[tuple[float, dict[int, tuple[str, float]]]]] = defaultdict(list)
        self.solo_pid: dict[int, int] = {}

    def run(self) -> None:
        while not self.stop.wait(1.0):
            sample = _sample()
            self.samples.append((time.time(), sample))
            t0 = self.live.t0_s
            companions = [p for p, (kind, _) in sample.items() if kind == "companion"]
            if companions:
                self.threads.append((time.time(), _threads(min(companions))))
            for pid in companions:
                vehicle = _solo_vehicle(pid)
                if vehicle is not None:
                    self.solo_pid[vehicle] = pid
                    self.solo[vehicle].append((time.time(), _thread_split(pid)))
            if self.profile_s and self.profile is None and t0 and time.time() > t0 + 2.0:
                # with --solo: the last solo vehicle's process (this checkout's code)
                pid = self.solo_pid[max(self.solo_pid)] if self.solo_pid else min(companions)
                self.profile = subprocess.Popen(
                    [str(Path(sys.executable).parent / "py-spy"), "record", "--pid", str(pid),
                     "--duration", str(int(self.profile_s)),
                     "--format", "raw", "--threads", "--gil", "--nonblocking", "--output",
                     str(self.profile_file)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def thread_window(self, start_s: float, end_s: float) -> dict[str, float]:
        """Thread name -> CPU % of one core of the first companion process in the window."""
        inside = [s for s in self.threads if start_s <= s[0] <= end_s]
        if len(inside) < 2:
            return {}
        (t_a, a), (t_b, b) = inside[0], inside[-1]
        pct = {k: 100.0 * (b[k] - a.get(k, 0.0)) / (t_b - t_a) for k in b}
        return dict(sorted(((k, v) for k, v in pct.items() if v >= 0.5), key=lambda kv: -kv[1]))

    def solo_window(self, vehicle: int, start_s: float, end_s: float
                    ) -> tuple[dict[str, float], float, float] | None:
        """Thread kind -> CPU % of one core of ``vehicle``'s own process in the window, and
        the window's first and last sample times (None: under two samples)."""
        inside = [s for s in self.solo.get(vehicle, []) if start_s <= s[0] <= end_s]
        if len(inside) < 2:
            return None
        (t_a, a), (t_b, b) = inside[0], inside[-1]
        split = {"main": 0.0, "mavsdk/other": 0.0, "zenoh": 0.0}
        for tid, (kind, cpu) in b.items():  # a thread that ended meanwhile is not counted
            split[kind] += 100.0 * (cpu - a.get(tid, (kind, 0.0))[1]) / (t_b - t_a)
        return split, t_a, t_b

    def profile_groups(self) -> dict[str, float]:
        """Share of the profiled companion's samples per group (idle samples excluded)."""
        if self.profile is None:
            return {}
        self.profile.wait()
        counts: dict[str, int] = defaultdict(int)
        for line in self.profile_file.read_text().splitlines():
            stack, _, n = line.rpartition(" ")
            if stack and n.isdigit():
                counts[_group(stack)] += int(n)
        total = sum(counts.values()) or 1
        return {k: v / total for k, v in sorted(counts.items(), key=lambda kv: -kv[1])}

    def window(self, start_s: float, end_s: float) -> dict[str, tuple[float, int]]:
        """kind -> (CPU % of one core summed over the kind's processes, processes): each
        process's CPU time between its first and last sample inside [start_s, end_s]."""
        first: dict[int, tuple[float, str, float]] = {}
        last: dict[int, tuple[float, float]] = {}
        for t, sample in self.samples:
            if start_s <= t <= end_s:
                for pid, (kind, cpu) in sample.items():
                    first.setdefault(pid, (t, kind, cpu))
                    last[pid] = (t, cpu)
        used: dict[str, float] = defaultdict(float)
        count: dict[str, int] = defaultdict(int)
        for pid, (t_a, kind, cpu_a) in first.items():
            t_b, cpu_b = last[pid]
            if t_b - t_a >= 2.0:
                used[kind] += 100.0 * (cpu_b - cpu_a) / (t_b - t_a)
                count[kind] += 1
        return {k: (used[k], count[k]) for k in used}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("n", type=int)
    parser.add_argument("--vehicles-per-process", type=int, default=1)
    parser.add_argument("--profile-s", type=float, default=0.0)
    parser.add_argument("--insecure", action="store_true",
                        help="a plain bus, one session per process; default: secured as "
                             "fleet-sim run, a session per vehicle to publish on, one per "
                             "process to receive on")
    parser.add_argument("--out", help="keep the flight's outputs and logs here")
    parser.add_argument("--solo", type=int, default=0,
                        help="the first K vehicles each alone in a process, reported one by one")
    parser.add_argument("--before", type=Path,
                        help="a folder holding an older companion package: the first solo "
                             "vehicle flies on it (a before/after in one flight)")
    parser.add_argument("--no-clock-check", action="store_true",
                        help="[clock] max_offset_s = 0 for every companion (they share this "
                             "host's clock): at load 12-22 the setup's check against the "
                             "starved emulator's GPS time refused every companion")
    parser.add_argument("--ready-timeout-s", type=float, default=None,
                        help="how long the vehicles have to settle at their starts "
                             "(default: fleet-sim run's)")
    parser.add_argument("--after", type=Path,
                        help="a folder holding the companion package every other companion "
                             "process flies on (default: this checkout's)")
    args = parser.parse_args()
    if args.before is not None and not (args.solo and (args.before / "companion").is_dir()):
        parser.error("--before DIR needs --solo K >= 1 and a companion package in DIR")
    if args.after is not None and not (args.after / "companion").is_dir():
        parser.error("--after DIR needs a companion package in DIR")
    header = _header.start()
    options = RunOptions(extra_time_s=EXTRA_S, vehicles_per_process=args.vehicles_per_process,
                         insecure=args.insecure, hear_vehicles=bool(args.solo),
                         **({"ready_timeout_s": args.ready_timeout_s}
                            if args.ready_timeout_s is not None else {}))
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or tmp
        run = SoloRun(line_abreast(args.n), Path(out), options, solo=args.solo,
                      before=args.before, after=args.after,
                      clock_check=not args.no_clock_check)
        sampler = Sampler(run, args.profile_s, Path(out) / "companion_profile.txt")
        sampler.start()
        started, steal = time.time(), Steal()
        result = run.run()
        stolen = steal.percent()
        sampler.stop.set()
        groups = sampler.profile_groups()
    live = result["live"]
    go = run.t0_s or 0.0
    windows = [("flying", FLYING_S), ("holding", HOLDING_S)] if run.t0_s else \
        [("positioning (no go)", (started + 30.0, time.time() - 5.0))]
    taken = live["decisions"] / live["decisions_expected"] if live.get("decisions_expected") else 0
    print(f"N = {args.n}, vehicles per process {options.vehicles_per_process}: ticks taken "
          f"{taken:.1%}, latency p99 {live.get('latency_ms', {}).get('p99')} ms, collisions "
          f"{result.get('collisions')}, arrived {result.get('all_arrived')}, load "
          f"{os.getloadavg()[0]:.2f}, CPU stolen "
          f"{'-' if stolen is None else f'{stolen:.0f} %'}" + ("" if run.t0_s else ", no go"))
    print(f"{'kind':10s} {'window':8s} {'n':>3s} {'CPU % total':>11s} {'% per process':>13s}")
    for name, (a, b) in windows:
        for kind, (pct, n) in sorted(sampler.window(go + a, go + b).items()):
            print(f"{kind:10s} {name:8s} {n:3d} {pct:11.1f} {pct / n:13.1f}")
    for name, (a, b) in windows:
        threads = sampler.thread_window(go + a, go + b)
        print(f"first companion process's threads, {name}, CPU %: "
              + ", ".join(f"{k} {v:.1f}" for k, v in threads.items()))
    if groups:
        print("first companion process, py-spy samples: "
              + ", ".join(f"{k} {v:.0%}" for k, v in groups.items()))
    period_s = run.scenario.scenario.dt_s
    for vehicle in run.ids[:args.solo]:
        code = (f"before ({args.before})" if args.before and vehicle == run.ids[0] else
                f"after ({args.after})" if args.after else "this checkout")
        for name, (a, b) in windows:
            got = sampler.solo_window(vehicle, go + a, go + b)
            if got is None:
                continue
            split, t_a, t_b = got
            ticks = [d for d in run.decisions if d.id == vehicle and t_a <= d.t_s <= t_b]
            total = sum(split.values())
            per_tick = 10.0 * total * (t_b - t_a) / max(len(ticks), 1)  # % of a core s -> ms
            p99 = float(np.percentile([d.latency_s for d in ticks], 99)) * 1e3 if ticks else None
            print(f"vehicle {vehicle} alone, {code}, {name}: {total:.1f} % of a core (main "
                  f"thread {split['main']:.1f}, MAVSDK/other threads {split['mavsdk/other']:.1f}, "
                  f"Zenoh threads {split['zenoh']:.1f}); {len(ticks)} decisions of "
                  f"{(t_b - t_a) / period_s:.0f} slots, {per_tick:.2f} ms CPU per decision, "
                  f"latency p99 {'-' if p99 is None else f'{p99:.1f}'} ms")
    header.finish()


if __name__ == "__main__":
    main()
