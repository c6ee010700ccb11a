"""The Zenoh fleet bus: one session, callbacks bridged into asyncio (key layout: :mod:`.keys`).

Zenoh Python has no async API and runs callbacks on its own threads; a slow callback stalls
the whole session. So a callback here (:class:`LoopBridge`, the one bridge) only copies the
payload bytes and hands them to the asyncio loop with ``call_soon_threadsafe``; decoding,
validation and counting of bad input happen on the loop, where nothing can block the network.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from . import security
from .config import ZenohSettings
from .keys import Keys
from .logs import RateLimited
from .schema import BadPayload, Payload, decode, encode

__all__ = ["MAX_PENDING", "Bus", "Keys", "LoopBridge", "key_and_bytes", "zenoh_config"]

log = logging.getLogger("companion.bus")
#: Samples handed to the loop and not yet run; beyond it (a stalled loop) new ones are dropped
#: and counted, so a flood cannot grow the loop's queue without bound.
MAX_PENDING = 10_000


def zenoh_config(settings: ZenohSettings, mode: str | None = None, fleet: str = "",
                 members: Sequence[int] | None = None) -> zenoh.Config:
    """A session config with explicit endpoints (none to listen on is none: Zenoh's own default
    would listen on every interface); multicast scouting off unless asked for; mutual TLS and
    the access control of fleet ``fleet`` with these ``members`` (:mod:`companion.security`)."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode or settings.mode))
    config.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    config.insert_json5("connect/endpoints", json.dumps(settings.connect))
    config.insert_json5("listen/endpoints", json.dumps(settings.listen))
    security.apply(config, settings, fleet, members)
    return config


class LoopBridge:
    """Zenoh callbacks that hand what they copy from a sample to a function on the asyncio loop.

    The callback runs on a Zenoh thread and does only ``extract(sample)`` (copy the key and the
    bytes) and queues it; at most ``max_pending`` samples wait for the loop. Samples that arrive
    while a hand-over is already scheduled ride along with it: one ``call_soon_threadsafe``
    (one wake-up of the loop) per burst, not per sample. Why: a fleet's states arrive in a burst
    every tick, and at 32 vehicles one wake-up per sample cost each companion more CPU than its
    decision."""

    def __init__(self, loop: asyncio.AbstractEventLoop, max_pending: int = MAX_PENDING) -> None:
        self.loop, self.max_pending = loop, max_pending
        self.dropped = RateLimited(log, "bus_backlog_dropped")
        self._queue: list[tuple[Callable[..., None], tuple[Any, ...]]] = []
        self._scheduled = False
        self._unlogged_drops = 0
        self._lock = threading.Lock()

    def callback(self, target: Callable[..., None],
                 extract: Callable[[zenoh.Sample], tuple[Any, ...]]) -> Callable[[zenoh.Sample], None]:
        """A Zenoh callback calling ``target(*extract(sample))`` on the loop."""
        def on_sample(sample: zenoh.Sample) -> None:  # Zenoh thread: copy and hand over only
            item = (target, extract(sample))
            with self._lock:
                if len(self._queue) >= self.max_pending:
                    self._unlogged_drops += 1
                    return
                self._queue.append(item)
                if self._scheduled:
                    return
                self._scheduled = True
            try:
                self.loop.call_soon_threadsafe(self._deliver)
            except RuntimeError:  # loop closed while shutting down
                pass

        return on_sample

    def _deliver(self) -> None:
        with self._lock:
            items, self._queue = self._queue, []
            self._scheduled = False
            drops, self._unlogged_drops = self._unlogged_drops, 0
        if drops:
            self.dropped.hit(drops, why=f"the loop fell {self.max_pending} samples behind")
        for target, args in items:
            target(*args)


def key_and_bytes(sample: zenoh.Sample) -> tuple[str, bytes]:
    """What a bus callback copies from a sample: its key and its payload bytes."""
    return str(sample.key_expr), sample.payload.to_bytes()


class Bus:
    """One Zenoh session for a process, with typed publish and loop-side delivery."""

    def __init__(self, session: zenoh.Session, keys: Keys, loop: asyncio.AbstractEventLoop) -> None:
        self.session = session
        self.keys = keys
        self.loop = loop
        self.bad = RateLimited(log, "bad_payload_ignored")
        self.bridge = LoopBridge(loop)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._entities: list[object] = []  # keeps subscribers and tokens declared

    @classmethod
    def open(cls, settings: ZenohSettings, fleet: str, loop: asyncio.AbstractEventLoop,
             mode: str | None = None, members: Sequence[int] | None = None) -> Bus:
        return cls(zenoh.open(zenoh_config(settings, mode, fleet, members)), Keys(fleet), loop)

    def put(self, key: str, payload: Payload) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._publishers[key] = self.session.declare_publisher(key)
        publisher.put(encode(payload))

    def put_raw(self, key: str, data: bytes) -> None:
        """Publish bytes as they are (tests use it to send garbage)."""
        self.session.put(key, data)

    def subscribe(self, key_expr: str, on_payload: Callable[[str, Payload], None]) -> None:
        """Deliver every valid payload on ``key_expr`` to ``on_payload(key, payload)`` on the loop."""
        def dispatch(key: str, data: bytes) -> None:
            try:
                payload = decode(data)
            except BadPayload as exc:
                self.bad.hit(key=key, why=str(exc)[:120])
                return
            on_payload(key, payload)

        self._entities.append(self.session.declare_subscriber(
            key_expr, self.bridge.callback(dispatch, key_and_bytes)))

    def declare_alive(self, vehicle: int) -> None:
        self._entities.append(self.session.liveliness().declare_token(self.keys.alive(vehicle)))

    def subscribe_alive(self, on_change: Callable[[str, bool], None]) -> None:
        """``on_change(vehicle_id, alive)`` on the loop for every token appearing or vanishing."""
        def vehicle_and_alive(sample: zenoh.Sample) -> tuple[str, bool]:
            where = self.keys.parse(str(sample.key_expr))
            return (where[1] if where else str(sample.key_expr),
                    sample.kind == zenoh.SampleKind.PUT)

        self._entities.append(self.session.liveliness().declare_subscriber(
            self.keys.alive_all, self.bridge.callback(on_change, vehicle_and_alive), history=True))

    def close(self) -> None:
        self._entities.clear()
        self._publishers.clear()
        self.session.close()
