"""The monitor's ear on the bus: liveliness tokens and every sample of one fleet (or of every
fleet: the airspace), into a model.

Vehicles are discovered by their liveliness tokens, queried with history, so a monitor started
late sees every vehicle already flying at once, and a process that dies is seen leaving at
once (its token vanishes with its session). Without a fleet name the monitor listens to
``fleet/**`` and ``fleet/*/alive/*``: every fleet on the network is found the same way, by its
tokens, with nothing to configure. Samples go in raw: the model decodes and counts garbage
itself, per key and reason.

The session is opened by :class:`companion.bus.Bus` (one way to open Zenoh), and its bridge
(:class:`companion.bus.LoopBridge`) hands the bytes, stamped with the receive time, to the
asyncio loop.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence

import zenoh

from companion.bus import Bus, key_and_bytes
from companion.config import ZenohSettings
from companion.keys import watched_keys

from .model import FleetModel


class BusSource:
    """Keeps ``model`` up to date from the bus while open."""

    def __init__(self, model: FleetModel, settings: ZenohSettings,
                 loop: asyncio.AbstractEventLoop, members: Sequence[int] | None = None) -> None:
        self.model = model
        self.bus = Bus.open(settings, model.fleet or "", loop,  # "": no fleet of its own, any fleet's ACL
                            members=members)
        samples, tokens = watched_keys(model.fleet)
        bridge = self.bus.bridge
        self._entities = [
            self.bus.session.liveliness().declare_subscriber(
                tokens, bridge.callback(model.on_token, _token), history=True),
            self.bus.session.declare_subscriber(
                samples, bridge.callback(model.on_sample, _stamped))]

    @property
    def session(self) -> zenoh.Session:
        return self.bus.session

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        self.bus.close()


def _token(sample: zenoh.Sample) -> tuple[str, bool]:
    """Token key and whether it appeared (Zenoh thread)."""
    return str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT


def _stamped(sample: zenoh.Sample) -> tuple[str, bytes, float]:
    """Key, bytes and receive time (Zenoh thread)."""
    return (*key_and_bytes(sample), time.time())
