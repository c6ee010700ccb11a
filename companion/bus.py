"""The Zenoh fleet bus: key expressions, one session, callbacks bridged into asyncio.

Zenoh Python has no async API and runs callbacks on its own threads; a slow callback stalls
the whole session. So a callback here only copies the payload bytes and hands them to the
asyncio loop with ``call_soon_threadsafe``; decoding, validation and counting of bad input
happen on the loop, where nothing can block the network.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import zenoh

from . import security
from .config import ZenohSettings
from .logs import RateLimited
from .schema import BadPayload, Payload, decode, encode

log = logging.getLogger("companion.bus")


@dataclass(frozen=True)
class Keys:
    """The fleet's key expressions: a public interface (documented in README.md, "The fleet bus")."""

    fleet: str

    def state(self, vehicle: int | str) -> str:
        return f"fleet/{self.fleet}/vehicles/{vehicle}/state"

    def decision(self, vehicle: int | str) -> str:
        return f"fleet/{self.fleet}/vehicles/{vehicle}/decision"

    def obstacle(self, obstacle: str) -> str:
        return f"fleet/{self.fleet}/obstacles/{obstacle}"

    def alive(self, vehicle: int | str) -> str:
        return f"fleet/{self.fleet}/alive/{vehicle}"

    @property
    def mission(self) -> str:
        return f"fleet/{self.fleet}/mission"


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


class Bus:
    """One Zenoh session for a process, with typed publish and loop-side delivery."""

    def __init__(self, session: zenoh.Session, keys: Keys, loop: asyncio.AbstractEventLoop) -> None:
        self.session = session
        self.keys = keys
        self.loop = loop
        self.bad = RateLimited(log, "bad_payload_ignored")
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

        def callback(sample: zenoh.Sample) -> None:  # Zenoh thread: copy and hand over only
            try:
                self.loop.call_soon_threadsafe(dispatch, str(sample.key_expr),
                                               sample.payload.to_bytes())
            except RuntimeError:  # loop closed while shutting down
                pass

        self._entities.append(self.session.declare_subscriber(key_expr, callback))

    def declare_alive(self, vehicle: int) -> None:
        self._entities.append(self.session.liveliness().declare_token(self.keys.alive(vehicle)))

    def subscribe_alive(self, on_change: Callable[[str, bool], None]) -> None:
        """``on_change(vehicle_id, alive)`` on the loop for every token appearing or vanishing."""
        def callback(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            vehicle = str(sample.key_expr).rsplit("/", 1)[-1]
            try:
                self.loop.call_soon_threadsafe(on_change, vehicle, alive)
            except RuntimeError:
                pass

        self._entities.append(self.session.liveliness().declare_subscriber(
            self.keys.alive("*"), callback, history=True))

    def close(self) -> None:
        self._entities.clear()
        self._publishers.clear()
        self.session.close()
