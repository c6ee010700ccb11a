"""The Zenoh fleet bus: one session, callbacks bridged into asyncio (key layout: :mod:`.keys`).

Zenoh Python has no async API and runs callbacks on its own threads; a slow callback stalls
the whole session. So a callback here (:class:`LoopBridge`, the one bridge) only copies the
payload bytes and hands them to the asyncio loop with ``call_soon_threadsafe``; decoding,
validation and counting of bad input happen on the loop, where nothing can block the network.
"""

from __future__ import annotations

import asyncio
import contextvars
import json
import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

import msgspec
import zenoh

from . import security
from .config import CompanionConfig, ZenohSettings, listen_warnings
from .keys import Keys
from .logs import RateLimited, event
from .schema import BadPayload, Payload, decode, encode

__all__ = ["MAX_PENDING", "Bus", "Keys", "LoopBridge", "acl_members", "key_and_bytes", "listen_key",
           "session_key", "zenoh_config"]

log = logging.getLogger("companion.bus")
#: Samples handed to the loop and not yet run; beyond it (a stalled loop) new ones are dropped
#: and counted, so a flood cannot grow the loop's queue without bound.
MAX_PENDING = 10_000
#: The handlers of one subscription, each with the context it subscribed from.
_Handlers = list[tuple[contextvars.Context, Callable[..., None]]]


def zenoh_config(settings: ZenohSettings, mode: str | None = None, fleet: str = "",
                 members: Sequence[int] | None = None, admit: Sequence[str] = ()) -> zenoh.Config:
    """A session config with explicit endpoints (none to listen on is none: Zenoh's own default
    would listen on every interface); multicast scouting off unless asked for; mutual TLS and
    the access control of fleet ``fleet`` with these ``members`` and, in an airspace, the
    fleets it admits (:mod:`companion.security`)."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode or settings.mode))
    config.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    config.insert_json5("connect/endpoints", json.dumps(settings.connect))
    config.insert_json5("listen/endpoints", json.dumps(settings.listen))
    for why in listen_warnings(settings):
        event(log, "listen_not_loopback", logging.WARNING, fleet=fleet, why=why)
    security.apply(config, settings, fleet, members, admit)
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


def session_key(config: CompanionConfig) -> bytes:
    """Vehicles with the same key can share one session: the same fleet and the same Zenoh
    settings (endpoints, mode and, secured, the credentials: each vehicle's own certificate
    makes its own key, so a secured vehicle never shares a session and the access control binds
    each session to one vehicle's keys) and the same fleet members (the access control's)."""
    return msgspec.json.encode((config.fleet.name, config.zenoh, acl_members(config)))


def listen_key(config: CompanionConfig) -> bytes:
    """Vehicles with the same key can share what they receive: :func:`session_key` but for
    their own credentials (every role may receive every fleet key, README "Security")."""
    zenoh_settings = msgspec.structs.replace(config.zenoh, tls_certificate="", tls_private_key="")
    return msgspec.json.encode((config.fleet.name, zenoh_settings, acl_members(config)))


def acl_members(config: CompanionConfig) -> list[int]:
    """The vehicle ids a vehicle's session admits: every vehicle of its fleet (each formation's
    states must reach the other formations, who avoid them), not only its formation's."""
    return sorted(config.fleet_formations)


def key_and_bytes(sample: zenoh.Sample) -> tuple[str, bytes]:
    """What a bus callback copies from a sample: its key and its payload bytes."""
    return str(sample.key_expr), sample.payload.to_bytes()


class Bus:
    """One Zenoh session for a process, with typed publish and loop-side delivery.

    ``listener``: another bus of this process that receives for this one (secured vehicles
    packed in one process, :mod:`companion.pack`): this bus's session publishes with its own
    vehicle's certificate and subscribes to nothing, so each sample is received, decrypted and
    decoded once per process, not once per vehicle."""

    def __init__(self, session: zenoh.Session, keys: Keys, loop: asyncio.AbstractEventLoop,
                 listener: Bus | None = None) -> None:
        self.session = session
        self.listener = listener
        self.keys = keys
        self.loop = loop
        self.bad = RateLimited(log, "bad_payload_ignored")
        self.bridge = LoopBridge(loop)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self.handler_failed = RateLimited(log, "bus_handler_failed")
        self._entities: list[object] = []  # keeps subscribers and tokens declared
        self._handlers: dict[str, _Handlers] = {}
        self._alive_handlers: _Handlers | None = None
        self._tokens: dict[int, zenoh.LivelinessToken] = {}

    @classmethod
    def open(cls, settings: ZenohSettings, fleet: str, loop: asyncio.AbstractEventLoop,
             mode: str | None = None, members: Sequence[int] | None = None,
             listener: Bus | None = None, admit: Sequence[str] = ()) -> Bus:
        return cls(zenoh.open(zenoh_config(settings, mode, fleet, members, admit)), Keys(fleet),
                   loop, listener)

    @classmethod
    def open_for(cls, config: CompanionConfig, loop: asyncio.AbstractEventLoop,
                 listener: Bus | None = None) -> Bus:
        """The session a vehicle's daemon flies on: the one place a companion opens the bus
        (vehicles flown by one process share it when :func:`session_key` is the same, and
        receive through ``listener`` when only their :func:`listen_key` is)."""
        return cls.open(config.zenoh, config.fleet.name, loop, members=acl_members(config),
                        listener=listener, admit=config.fleet.admit)

    def put(self, key: str, payload: Payload) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._publishers[key] = self.session.declare_publisher(key)
        publisher.put(encode(payload))

    def put_raw(self, key: str, data: bytes) -> None:
        """Publish bytes as they are (tests use it to send garbage)."""
        self.session.put(key, data)

    def subscribe(self, key_expr: str, on_payload: Callable[[str, Payload], None]) -> None:
        """Deliver every valid payload on ``key_expr`` to ``on_payload(key, payload)`` on the loop.

        Several handlers of one key expression (the daemons of a process flying several
        vehicles, :mod:`companion.pack`) share one Zenoh subscriber: each sample is decoded
        once and handed to each handler in turn, in the context it subscribed from (so its
        log lines name its vehicle), and a handler that raises is logged and counted without
        keeping the sample from the others."""
        if self.listener is not None:
            self.listener.subscribe(key_expr, on_payload)
            return
        handlers = self._handlers.get(key_expr)
        if handlers is None:
            handlers = self._handlers[key_expr] = []

            def dispatch(key: str, data: bytes) -> None:
                try:
                    payload = decode(data)
                except BadPayload as exc:
                    self.bad.hit(key=key, why=str(exc)[:120])
                    return
                for context, handler in handlers:
                    context.run(self._guarded, handler, key, payload)

            self._entities.append(self.session.declare_subscriber(
                key_expr, self.bridge.callback(dispatch, key_and_bytes)))
        handlers.append((contextvars.copy_context(), on_payload))

    def _guarded(self, handler: Callable[..., None], *args: Any) -> None:
        try:
            handler(*args)
        except Exception as exc:  # noqa: BLE001  one daemon's bug must not deafen the others
            self.handler_failed.hit(handler=getattr(handler, "__qualname__", repr(handler)),
                                    why=f"{type(exc).__name__}: {exc}"[:200])

    def declare_alive(self, vehicle: int) -> None:
        self._tokens[vehicle] = self.session.liveliness().declare_token(self.keys.alive(vehicle))

    def leave(self, vehicle: int, owner: object) -> None:
        """A daemon of a shared session stops: its token goes (the others see it leave, as if
        its process had exited) and the bound-method handlers of ``owner`` are dropped."""
        token = self._tokens.pop(vehicle, None)
        if token is not None:
            token.undeclare()
        if self.listener is not None:
            self.listener.leave(vehicle, owner)
        for handlers in [*self._handlers.values(), self._alive_handlers or []]:
            handlers[:] = [h for h in handlers if getattr(h[1], "__self__", None) is not owner]

    def subscribe_alive(self, on_change: Callable[[str, bool], None]) -> None:
        """``on_change(vehicle_id, alive)`` on the loop for every token appearing or vanishing
        (several handlers share one subscriber, as in :meth:`subscribe`)."""
        if self.listener is not None:
            self.listener.subscribe_alive(on_change)
            return
        if self._alive_handlers is None:
            handlers = self._alive_handlers = []

            def vehicle_and_alive(sample: zenoh.Sample) -> tuple[str, bool]:
                where = self.keys.parse(str(sample.key_expr))
                return (where[1] if where else str(sample.key_expr),
                        sample.kind == zenoh.SampleKind.PUT)

            def dispatch(vehicle: str, alive: bool) -> None:
                for context, handler in handlers:
                    context.run(self._guarded, handler, vehicle, alive)

            self._entities.append(self.session.liveliness().declare_subscriber(
                self.keys.alive_all, self.bridge.callback(dispatch, vehicle_and_alive),
                history=True))
        self._alive_handlers.append((contextvars.copy_context(), on_change))

    def counters(self) -> list[RateLimited]:
        """What this session refused or dropped (and its listener's, which receives for it)."""
        own = [self.bad, self.bridge.dropped, self.handler_failed]
        return own + (self.listener.counters() if self.listener is not None else [])

    def close(self) -> None:
        for counter in self.counters():
            counter.flush()  # the last line of each count is its exact total
        self._tokens.clear()
        self._entities.clear()
        self._publishers.clear()
        self.session.close()
