"""The companion's ADS-B feed: PX4's ADSB_VEHICLE in, ``adsb`` obstacle tracks on the bus out.

PX4 forwards ADSB_VEHICLE (id 246) from its receiver (a pingRX, a uAvionix, a FLARM) on the
companion's MAVLink link. It is read with MAVSDK's ``mavlink_direct``, as the companion
reads LOCAL_POSITION_NED, not with MAVSDK's ``transponder`` plugin: the plugin's
``AdsbVehicle`` has no ``flags`` (so no way to tell a valid position from an invalid one),
raises inside its own callback for an emitter type outside its enum (printed on stdout and
the report lost), and would be one more plugin instance per vehicle.

The callback runs on MAVSDK's thread and only appends ``(fields_json, receipt_s)`` to a
bounded queue (:data:`QUEUE_MAX`; a flood beyond it drops the oldest, counted): no loop wake-up
per report. The control loop drains it once per tick (:meth:`AdsbFeed.drain`): each report is
checked and converted by :class:`companion.adsb.AdsbTraffic`; a track to publish goes into the
daemon's own view at once and onto the bus (``fleet/<fleet>/obstacles/adsb-<icao>``). Several
vehicles hearing one aircraft publish on the same key, one at a time (its owner, or a backup
when the owner's tracks stop: :mod:`companion.adsb`), the newest measurement winning.
"""

from __future__ import annotations

import contextvars
import json
import logging
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from .adsb import AdsbSettings, AdsbTraffic
from .logs import RateLimited, event
from .schema import ObstacleTrack

log = logging.getLogger("companion.adsb")

#: Reports queued between two ticks at most (500 aircraft at 2 Hz for 2 ticks of 20 Hz need
#: 100; a 10 kHz flood keeps only this many newest).
QUEUE_MAX = 1000
#: Reports handled per tick at most: the CPU bound of a tick (~20 µs each: 10 ms).
PER_TICK_MAX = 500
#: A queued report older than this when the control loop gets to it (a daemon in its setup,
#: or stalled) is dropped, counted as ``late``: a track published now must be fresh. One
#: broadcast interval at 1 Hz: at 0.5 s, flights on this loaded 2-core machine dropped 6 of 30
#: reports a vehicle (0.56-0.58 s old), its control loop that late.
MAX_QUEUED_AGE_S = 1.0
#: Counters told as log lines (each a RateLimited event ``adsb_<name>``).
TOLD = ("refused", "own_fleet", "too_far", "too_many", "dropped", "late")


class AdsbFeed:
    """One vehicle's ADS-B: the subscription, the queue, the tracker and its counts."""

    def __init__(self, settings: AdsbSettings, origin: tuple[float, float, float],
                 forget_s: float, rank: tuple[int, int] = (0, 1)) -> None:
        """``rank``: this vehicle's index among the fleet's vehicles, and their number."""
        self.traffic = AdsbTraffic(settings, origin, rank)
        self.forget_s = forget_s
        self.queue: deque[tuple[str, float]] = deque(maxlen=QUEUE_MAX)
        #: Reports the callback queued, and how many the queue's bound dropped.
        self.received = 0
        self.dropped = 0
        self.counters = {name: RateLimited(log, f"adsb_{name}") for name in TOLD}
        self._handle: object | None = None
        self._plugin: Any = None
        self._heard_any = False

    def attach(self, direct_plugin: Any) -> None:
        """Subscribe to ADSB_VEHICLE on a MAVSDK ``MavlinkDirect`` plugin (the link's, from
        :func:`companion.mavsdk_compat.direct_plugin`)."""
        context = contextvars.copy_context()

        def on_message(message: Any, _user_data: object) -> None:
            context.run(self.on_message, message.fields_json, time.time())

        self._plugin = direct_plugin
        self._handle = direct_plugin.subscribe_message("ADSB_VEHICLE", on_message)

    def on_message(self, fields_json: str, receipt_s: float) -> None:
        """On MAVSDK's thread: queue, nothing more (a full queue drops its oldest)."""
        if len(self.queue) == QUEUE_MAX:
            self.dropped += 1
        self.queue.append((fields_json, receipt_s))
        self.received += 1

    def drain(self, reference_ned_m: tuple[float, float, float] | None,
              newest_on_bus: Callable[[str], float | None],
              publish: Callable[[ObstacleTrack], None], now_s: float | None = None) -> int:
        """Handle what was queued (at most :data:`PER_TICK_MAX`; older than
        :data:`MAX_QUEUED_AGE_S` at ``now_s``, default now: dropped); returns tracks published."""
        published = 0
        newest_s = None
        now_s = time.time() if now_s is None else now_s
        for _ in range(min(len(self.queue), PER_TICK_MAX)):
            fields_json, receipt_s = self.queue.popleft()
            newest_s = receipt_s
            if now_s - receipt_s > MAX_QUEUED_AGE_S:
                self.traffic.counts["late"] += 1
                self.counters["late"].hit(age_s=round(now_s - receipt_s, 2), why="an ADS-B "
                                          "report queued longer than the control loop allows")
                continue
            try:
                fields = json.loads(fields_json)
            except ValueError:
                fields = None
            before = self.traffic.counts.copy()
            track = self.traffic.offer(fields if isinstance(fields, dict) else {}, receipt_s,
                                       reference_ned_m, newest_on_bus)
            if track is not None:
                if not self._heard_any:
                    self._heard_any = True
                    event(log, "adsb_traffic_heard", id=track.id, radius_m=track.radius_m,
                          why="PX4 forwards ADS-B traffic; it is avoided and published")
                publish(track)
                published += 1
            else:
                self._tell(before)
        if self.dropped:
            self.counters["dropped"].hit(n=self.dropped, why=f"more than {QUEUE_MAX} ADS-B "
                                         "reports between two ticks: the oldest were dropped")
            self.dropped = 0
        if newest_s is not None:  # on the reports' clock: what was not heard since forget_s
            self.traffic.forget(newest_s, self.forget_s)
        return published

    def _tell(self, before: dict[str, int]) -> None:
        changed = [k for k, n in self.traffic.counts.items() if n != before.get(k, 0)]
        for reason in changed:
            if reason in ("rate_limited", "skipped_heard"):
                continue  # the normal case of several receivers and a fast receiver
            name = reason if reason in self.counters else "refused"
            fields = {"why": self.traffic.last_refused, "reason": reason} \
                if name == "refused" else {}
            self.counters[name].hit(**fields)

    def close(self) -> None:
        if self._handle is not None and self._plugin is not None:
            self._plugin.unsubscribe_message(self._handle)
            self._handle = None

    def summary(self) -> dict[str, int]:
        """Every count, for the shutdown line."""
        return {"received": self.received, **dict(self.traffic.counts)}
