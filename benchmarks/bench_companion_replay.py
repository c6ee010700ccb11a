"""Benchmark: one companion's loop-side cost, replayed from a kept live flight, without a fleet.

Run: .venv/bin/python benchmarks/bench_companion_replay.py OUT [--vehicle V] [--rounds R]
                                                               [--delay-s D]
     (OUT: a live flight's output folder, with ``fleet.toml`` and ``flight.mcap``, e.g.
     ``bench_fleet_cpu.py 32 --solo 2 --out OUT``; prefix ``PYTHONPATH=DIR`` to time the
     ``companion`` package under DIR instead: a before/after on the same inputs)

Why: a live flight of 32 takes the whole machine, and on a shared machine its CPU figures move
by 2x from one flight to the next. Here vehicle V's daemon gets the flight's bus samples as
its process received them (every vehicle's states, the obstacle tracks; re-encoded as on the
bus, in receive order, the clock set to each receive time; ``--delay-s D``: received D after
its measurement) through the bus's own dispatch
(decode, checks, the fleet view), and at every control slot after the mission go it decides
as its tick does (``Daemon._decide`` on V's recorded state, then ``Daemon._plan_ahead``).
Not replayed: MAVSDK, Zenoh and the setpoint (the live benchmark measures those threads).

``benchmarks/companion_replay_32`` holds the fleet file and scenario of ``bench_fleet_cpu.py 32``
(no credentials: the replay opens no bus), for ``--synthetic``.

Printed: the CPU per bus sample and per tick (best of R rounds, each from a fresh daemon), in
% of one core at the flight's sample and tick rates, and a digest of every decision's
acceleration, feasibility and basis: two packages that print the same digest decided the
same, bit for bit, on the same inputs.
"""

from __future__ import annotations

import argparse
import hashlib
import struct
import time
from pathlib import Path

import _header  # benchmarks/_header.py: the run's header and footer
import numpy as np
from mcap.reader import make_reader

import companion
from companion.bus import Bus
from companion.config import load_config
from companion.daemon import Daemon
from companion.keys import Keys
from companion.logs import RateLimited, setup
from companion.monitor.codec import from_json
from companion.schema import MissionGo, ObstacleTrack, VehicleState, encode


class _ReplayBus:
    """What ``Daemon._on_state`` / ``_on_obstacle`` use of a bus, and the bus's own dispatch."""

    def __init__(self, fleet: str) -> None:
        self.keys = Keys(fleet)
        self.bad = RateLimited(setup("bench"), "bad_payload_ignored")
        self._handlers: dict[str, object] = {}


def _dispatcher(daemon: Daemon, fleet: str):  # type: ignore[no-untyped-def]
    """The bus's dispatch of one (key, bytes) to the daemon's handlers, as live: through
    ``Bus.subscribe`` on a bus whose session only records the Zenoh callback."""

    class _Session:
        def __init__(self) -> None:
            self.callbacks: dict[str, object] = {}

        def declare_subscriber(self, key_expr: str, callback: object) -> object:
            self.callbacks[key_expr] = callback
            return object()

    bus = Bus.__new__(Bus)
    Bus.__init__(bus, _Session(), Keys(fleet), None)  # type: ignore[arg-type]
    # the bridge's hand-over is bypassed: its target is called directly, as on the loop
    delivered: dict[str, object] = {}

    def callback(target, extract):  # type: ignore[no-untyped-def]
        return target

    bus.bridge.callback = callback  # type: ignore[method-assign]
    bus.subscribe(Keys(fleet).all_states, daemon._on_state)  # noqa: SLF001
    bus.subscribe(Keys(fleet).all_obstacles, daemon._on_obstacle)  # noqa: SLF001
    delivered.update(bus.session.callbacks)  # type: ignore[attr-defined]
    daemon.bus = bus
    return delivered[Keys(fleet).all_states], delivered[Keys(fleet).all_obstacles]


def one_round(out: Path, vehicle: int, samples: list[tuple[float, str, bytes, object]],
              t0_s: float, end_s: float) -> tuple[float, int, float, int, str, dict[str, int]]:
    config = load_config(out / "fleet.toml", vehicle)
    daemon = Daemon(config)
    on_state, on_obstacle = _dispatcher(daemon, config.fleet.name)
    clock = [0.0]
    daemon._now = lambda: clock[0]  # type: ignore[method-assign]  # noqa: SLF001
    period = config.period_s
    digest = hashlib.blake2b(digest_size=12)
    bases: dict[str, int] = {}
    own: VehicleState | None = None
    sample_s = tick_s = 0.0
    n_samples = n_ticks = 0
    slot = (np.floor(t0_s / period) + 0.5) * period
    daemon.phase = "positioning"
    daemon.t0_s = t0_s
    i = 0
    while slot < end_s:
        while i < len(samples) and samples[i][0] <= slot:
            recv_s, key, data, record = samples[i]
            clock[0] = recv_s
            handler = on_state if isinstance(record, VehicleState) else on_obstacle
            start = time.process_time()
            handler(key, data)
            if recv_s >= t0_s:  # timed from the go on, as the ticks
                sample_s += time.process_time() - start
                n_samples += 1
            if isinstance(record, VehicleState) and record.id == vehicle:
                own = record
            i += 1
        if own is not None and own.status in ("flying", "arrived"):
            clock[0] = slot
            daemon.phase = own.status
            pos, vel = np.array(own.position_ned_m), np.array(own.velocity_ned_mps)
            start = time.process_time()
            decision, basis, _missing, agreed = daemon._decide(slot, slot, pos, vel, slot)  # noqa: SLF001
            daemon._plan_ahead(slot)  # noqa: SLF001
            tick_s += time.process_time() - start
            n_ticks += 1
            bases[basis] = bases.get(basis, 0) + 1
            digest.update(np.asarray(decision.accel_ned_mps2, dtype=float).tobytes())
            digest.update(np.asarray(agreed[0], dtype=float).tobytes())
            digest.update(struct.pack("<?i", decision.feasible, decision.group) + basis.encode())
        slot += period
    return sample_s, n_samples, tick_s, n_ticks, digest.hexdigest(), bases


def synthetic(out: Path, delay_s: float, duration_s: float = 20.0, speed_mps: float = 3.0
              ) -> tuple[list[tuple[float, str, bytes, object]], float]:
    """A healthy flight of the fleet in ``out/fleet.toml``, made up: every member flies north
    at ``speed_mps`` from its start to its target and measures and publishes its state every
    slot (10 ms before it), with its plan row as it would compute it (on the snapshot one lead
    ahead, every member's row from one view fed the same states), and the scenario's obstacle
    track every slot; each received ``delay_s`` after its measurement. Returns the samples and
    the go (t = 0 at a slot's start, far from the epoch as a live flight)."""
    from companion.plans import _rows
    from companion.routes import retarget
    from companion.scenario import load_scenario

    scenario = load_scenario(out / "scenario.toml")
    ref = Daemon(load_config(out / "fleet.toml", scenario.vehicles[0].id))
    view, cfg, period = ref.view, ref.cfg, ref.cfg.period_s
    keys, members = Keys(cfg.fleet.name), sorted(v.id for v in scenario.vehicles)
    specs = {v.id: v for v in scenario.vehicles}
    t0 = round(1.8e9 / period) * period
    samples: list[tuple[float, str, bytes, object]] = []
    rows: dict[int, tuple[float, object]] = {}
    for k in range(int(duration_s / period)):
        slot = t0 + (k + 0.5) * period
        t_meas, t = slot - 0.01, slot - 0.01 - t0
        for o in scenario.obstacles:
            track = ObstacleTrack(3, o.id, t_meas, tuple(float(a + b * t) for a, b in zip(
                o.start, o.velocity)), tuple(map(float, o.velocity)), o.radius_m, "scenario")
            view.add_obstacle(track, slot)
            samples.append((t_meas + delay_s, keys.obstacle(o.id), encode(track), track))
        states = []
        for index, vid in enumerate(members):
            v = specs[vid]
            north = min(speed_mps * t, v.target[0] - v.start[0])
            moving = north < v.target[0] - v.start[0]
            plan_t, row = rows.get(vid, (0.0, None))
            state = VehicleState(
                3, vid, t_meas, (v.start[0] + north, v.start[1], v.start[2]),
                (speed_mps if moving else 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), tuple(v.target),
                index, "OFFBOARD", True, 0, "flying" if moving else "arrived", cfg.formation,
                plan_t, row.packed if row else b"", row.index if row else -1,
                row.ok if row else False)
            view.add_state(state, slot)
            states.append(state)
            samples.append((t_meas + delay_s, keys.state(vid), encode(state), state))
        snap = view.snapshot(view.snapshot_time(slot + ref.plan_lead_s))
        if not snap.missing and snap.ids:
            snap = retarget(snap, ref.route.progress)
            computed = _rows(ref.planner, snap, list(range(len(snap.ids))),
                             snap.avoid(cfg.limits.d_safe_m), cfg.mission.strategy)
            rows = {vid: (snap.time_s, r) for vid, r in zip(snap.ids, computed)}
    samples.sort(key=lambda sample: sample[0])
    return samples, t0


def _recorded(args: argparse.Namespace) -> tuple[list[tuple[float, str, bytes, object]], list[float]]:
    """The flight's states and obstacle tracks as (receive time, key, bus bytes, payload), in
    receive order, and its mission go times."""
    samples: list[tuple[float, str, bytes, object]] = []
    gos: list[float] = []
    with open(args.out / "flight.mcap", "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if schema is None or schema.name not in ("VehicleState", "ObstacleTrack", "MissionGo"):
                continue  # only what the replayed daemon hears, of the types it decides on
            record = from_json(schema.name, message.data)
            if isinstance(record, MissionGo):
                gos.append(record.t0_s)
            else:
                recv_s = message.log_time / 1e9 if args.delay_s is None else \
                    record.t_meas_s + args.delay_s
                samples.append((recv_s, channel.topic, encode(record), record))
    samples.sort(key=lambda sample: sample[0])
    return samples, gos


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--vehicle", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--synthetic", action="store_true",
                        help="not the recording: a made-up healthy flight of OUT's fleet and "
                             "scenario (see synthetic()), received --delay-s (default 5 ms) "
                             "after each measurement")
    parser.add_argument("--delay-s", type=float,
                        help="each sample received this long after its measurement, not when "
                             "the flight's process received it: the flight as on an unloaded "
                             "machine (a live flight of 32 here is late enough that members go "
                             "missing and its daemons decide individually)")
    args = parser.parse_args()
    header = _header.start()
    if args.synthetic:
        samples, t0_s = synthetic(args.out, 0.005 if args.delay_s is None else args.delay_s)
        gos = [t0_s]
    else:
        samples, gos = _recorded(args)
    if not gos:
        raise SystemExit(f"{args.out}: the flight had no mission go; replay a flight that flew")
    t0_s, end_s = gos[0], samples[-1][0]
    best = None
    for _ in range(args.rounds):
        got = one_round(args.out, args.vehicle, samples, t0_s, end_s)
        best = got if best is None or got[0] + got[2] < best[0] + best[2] else best
    sample_s, n_samples, tick_s, n_ticks, digest, bases = best
    flight_s = end_s - t0_s
    print(f"companion package: {Path(companion.__file__).parent}")
    print(f"flight {args.out}, vehicle {args.vehicle}: {n_samples} bus samples, {n_ticks} ticks "
          f"replayed ({', '.join(f'{k} {v}' for k, v in sorted(bases.items()))}); best of "
          f"{args.rounds}")
    print(f"per bus sample {1e6 * sample_s / max(n_samples, 1):.1f} us, per tick "
          f"{1e3 * tick_s / max(n_ticks, 1):.3f} ms; at the flight's rates "
          f"{100 * sample_s / flight_s:.2f} + {100 * tick_s / flight_s:.2f} % of a core")
    print(f"decisions digest {digest}")
    header.finish()


if __name__ == "__main__":
    main()
