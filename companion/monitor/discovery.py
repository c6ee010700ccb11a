"""The monitor's ear on the bus: liveliness tokens and every sample of one fleet, into a model.

Vehicles are discovered by their liveliness tokens, queried with history, so a monitor started
late sees every vehicle already flying at once, and a process that dies is seen leaving at
once (its token vanishes with its session). Samples under ``fleet/<fleet>/**`` go in raw: the
model decodes and counts garbage itself, per key and reason.

The session is opened by :class:`companion.bus.Bus` (one way to open Zenoh), and as there,
Zenoh callbacks only stamp the receive time and hand the bytes to the asyncio loop.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence

import zenoh

from companion.bus import Bus
from companion.config import ZenohSettings

from .model import FleetModel


class BusSource:
    """Keeps ``model`` up to date from the bus while open."""

    def __init__(self, model: FleetModel, settings: ZenohSettings,
                 loop: asyncio.AbstractEventLoop, members: Sequence[int] | None = None) -> None:
        self.model, self.loop = model, loop
        self.bus = Bus.open(settings, model.fleet, loop, members=members)
        self.bus.subscribe_alive(model.on_alive)
        self._subscriber = self.bus.session.declare_subscriber(f"fleet/{model.fleet}/**",
                                                               self._on_sample)

    @property
    def session(self) -> zenoh.Session:
        return self.bus.session

    def _on_sample(self, sample: zenoh.Sample) -> None:  # Zenoh thread: stamp, copy, hand over
        try:
            self.loop.call_soon_threadsafe(self.model.on_sample, str(sample.key_expr),
                                           sample.payload.to_bytes(), time.time())
        except RuntimeError:  # loop closed while shutting down
            pass

    def close(self) -> None:
        self._subscriber.undeclare()
        self.bus.close()
