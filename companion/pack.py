"""Several vehicles' daemons in one process: one asyncio loop, one Zenoh session, N vehicles.

Why: on a small machine one Python process per vehicle costs a fixed share of a core before it
decides anything (the interpreter's loop, MAVSDK's threads, a Zenoh session and its threads,
every fleet state decoded in every process). Packed, the vehicles of one process share that:
each sample of the bus is received and decoded once per process and handed to every daemon.

What stays per vehicle (a real airframe still runs one daemon per process, and each daemon
here is exactly that daemon): its own MAVSDK instance and MAVLink link, its own plan rows,
phase, offboard and failsafe state, and its own decisions (no daemon reads another's decisions
except through the bus, as between processes). Two things are shared besides the session:
the combination of a snapshot's plan rows, which is the same for every member holding the same
inputs (:class:`companion.plans.Combinations`: taken only on a bit-identical digest of them),
and the fleet view of the daemons of one formation (:func:`companion.daemon.view_key`): what
the bus says, each sample kept and gated once for all of them, and each snapshot built once
(each daemon's own state enters it when that daemon publishes it, as in its own view).

Failure isolation: each daemon runs as its own task in its own context (its log lines carry
``"vehicle"``). A daemon that fails (setup refused, its link lost, an exception) ends alone:
its ``finally`` stops its offboard stream (its PX4 holds), its liveliness token goes, the
others fly on; a bus handler that raises is counted and skipped for that daemon only
(:meth:`companion.bus.Bus.subscribe`). What is shared is the loop: a daemon that blocked it
would starve the others, who then log ``stalled`` as a starved process does. A crash of the
process is K companions dying at once; the fleet's fault handling covers that as it covers one.
Sessions: vehicles share one when their fleet and Zenoh settings are the same
(:func:`companion.bus.session_key`), else each group opens its own, in one place
(:meth:`companion.bus.Bus.open_for`). Secured, every vehicle has its own certificate and so its
own session to publish on, but the first session of the process receives for all of them
(:func:`companion.bus.listen_key`): one subscriber per key expression per process, as insecure.
"""

from __future__ import annotations

import asyncio
import contextvars
import logging
import signal
from collections.abc import Callable, Coroutine, Sequence
from typing import Any

from .bus import Bus, listen_key, session_key
from .buslink import DAEMON_POLL_S, BusLink
from .config import CompanionConfig
from .daemon import Daemon
from .fleetview import FleetView
from .logs import VEHICLE, event
from .plans import Combinations

__all__ = ["parse_vehicles", "run_pack"]

log = logging.getLogger("companion.pack")
#: Runs one vehicle's daemon on a shared session until ``stop``; returns its exit code.
Runner = Callable[[CompanionConfig, asyncio.Event, tuple[Bus, BusLink]], Coroutine[Any, Any, int]]


def parse_vehicles(text: str) -> list[int]:
    """``"0-7"``, ``"3"``, ``"0,2,5-6"`` -> sorted distinct ids; ValueError saying what is wrong."""
    ids: set[int] = set()
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        try:
            lo, hi = int(first), int(last if dash else first)
        except ValueError:
            raise ValueError(f"expected ids like 0-7 or 0,2,5-6, got {text!r}") from None
        if not 0 <= lo <= hi <= 254:
            raise ValueError(f"expected ids in [0, 254], low to high, got {part.strip()!r}")
        ids.update(range(lo, hi + 1))
    return sorted(ids)


async def _isolated(fly: Runner, config: CompanionConfig, stop: asyncio.Event,
                    shared: tuple[Bus, BusLink]) -> int:
    """One vehicle's daemon; an exception ends it alone (logged at once), never the others."""
    try:
        return await fly(config, stop, shared)
    except Exception as exc:  # noqa: BLE001  a bug in one daemon must not stop the others
        event(log, "vehicle_failed", logging.ERROR, why=f"{type(exc).__name__}: {exc}; its "
              "daemon stopped its offboard stream on the way out (PX4 holds), the others fly on")
        return 1


async def run_pack(configs: Sequence[CompanionConfig], stop: asyncio.Event | None = None,
                   fly: Runner | None = None) -> int:
    """Fly every vehicle of ``configs`` in this process until SIGINT/SIGTERM/SIGHUP (or
    ``stop``). Returns the worst exit code: 0 all stopped cleanly, 1 one could not be set up
    (or failed), each failure logged with its vehicle. ``fly`` (tests): instead of a daemon."""
    loop = asyncio.get_running_loop()
    combinations = Combinations()
    views: dict[bytes, FleetView] = {}

    async def daemon(config: CompanionConfig, stop: asyncio.Event,
                     shared: tuple[Bus, BusLink]) -> int:
        return await Daemon(config, combinations, views).run(stop, shared)

    fly = fly or daemon
    if stop is None:
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            loop.add_signal_handler(sig, stop.set)
    sessions: dict[bytes, tuple[Bus, BusLink]] = {}
    listeners: dict[bytes, Bus] = {}
    tasks: dict[int, asyncio.Task[int]] = {}
    try:
        for config in configs:
            key = session_key(config)
            if key not in sessions:
                bus = Bus.open_for(config, loop, listeners.get(listen_key(config)))
                listeners.setdefault(listen_key(config), bus)
                sessions[key] = (bus, BusLink(bus.session, log, every_s=DAEMON_POLL_S))
            context = contextvars.copy_context()
            context.run(VEHICLE.set, config.vehicle_id)
            tasks[config.vehicle_id] = loop.create_task(
                _isolated(fly, config, stop, sessions[key]), context=context)
        event(log, "pack_started", vehicles=sorted(tasks), sessions=len(sessions),
              receiving=len(listeners),
              why="one process, one loop; each vehicle its own daemon and MAVLink link")
        codes = await asyncio.gather(*tasks.values())
    finally:
        for bus, _ in sessions.values():
            bus.close()
    return max(codes, default=0)
