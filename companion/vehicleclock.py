"""The host clock against the vehicle's GPS time: PX4's SYSTEM_TIME, with TIMESYNC for the
link delay.

Why: the formation's consensus compares each member's measurement times with the receiver's
own clock (:mod:`companion.fleetview`), so every companion's host clock must agree with the
others'. PX4 carries GPS time (SYSTEM_TIME ``time_unix_usec``, GPS-disciplined on a real
board, the host's realtime clock in SITL), which gives every host a common reference: the
companion measures ``offset_s = host - GPS`` (positive: the host is ahead), publishes it in
its state, refuses offboard when it exceeds the bound the consensus tolerates
(:func:`clock_refusal`), and can run its whole time base on the vehicle's GPS time instead
(``[clock] time_base = "gps"``).

The measurement: each SYSTEM_TIME gives ``receipt - gps = offset + delay``, the delay being
PX4's stream scheduling plus the link. The smallest of the last ``window`` samples is the one
that travelled fastest; the link's share of it is half the smallest TIMESYNC round trip (our
own requests, answered by PX4 with its boot time). ``offset = min(receipt - gps) - rtt_min/2``.

The bound (derived from :mod:`companion.fleetview`): a receiver refuses a state stamped more
than ``FUTURE_TOLERANCE_S`` (50 ms) ahead of its own clock at receipt, and a member whose
newest state is older than ``usable_age_s`` (3 control periods, 150 ms at 20 Hz) at the
snapshot is missing from it. A state is up to one period plus the bus latency old when it is
used (50-100 ms here), so a sender's clock ahead of a receiver's by more than 50 ms, or behind
it by more than ~50 ms, makes it missing at some or all ticks (the fleet then avoids
individually, never not at all). The consensus thus tolerates 50 ms between any two members'
clocks: :data:`DEFAULT_MAX_OFFSET_S` per vehicle against GPS time keeps every vehicle within it
of a fleet whose other hosts are synchronised; a fleet where every host may drift needs half
of it (``max_offset_s = 0.025``), since two vehicles at opposite extremes differ by twice the
bound.

Bad input: a SYSTEM_TIME of 0 (PX4 without a time) is ignored; one that disagrees with the
estimate by more than :data:`JUMP_S` (GPS time jumping back an hour, a spoofer, a glitch) is
refused and counted, and the estimate keeps its value; only :data:`RESTART_AFTER` consecutive
samples that agree with each other restart it (a real correction of PX4's time). A time base
on GPS time never follows an offset outside the bound (:attr:`GpsClock.base_offset_s`).
"""

from __future__ import annotations

import contextvars
import json
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Literal

import msgspec

from .fleetview import FUTURE_TOLERANCE_S
from .logs import RateLimited, event
from .structs import Strict

log = logging.getLogger("companion.clock")

__all__ = ["ClockSettings", "ClockWatch", "DEFAULT_MAX_OFFSET_S", "GpsClock", "clock_refusal"]

#: The default bound on ``|host - GPS|``: the pairwise skew the consensus tolerates (see above).
DEFAULT_MAX_OFFSET_S = FUTURE_TOLERANCE_S
#: A SYSTEM_TIME this far from the estimate is refused (a jump, not a measurement).
JUMP_S = 1.0
#: This many consecutive refused samples that agree (within ``JUMP_S``) restart the estimate.
RESTART_AFTER = 5
#: Samples (one a second from PX4) the estimate is the minimum over.
WINDOW = 16
#: The estimate is known after this many samples.
MIN_SAMPLES = 3
#: Our TIMESYNC requests, one every this often; replies older than ``TIMESYNC_PENDING`` are lost.
TIMESYNC_EVERY_S = 1.0
TIMESYNC_PENDING = 8
#: PX4's SYSTEM_TIME is not sent before 2001-01-01 (its "no time yet"): such a value is no time.
EPOCH_2001_US = 978307200 * 1_000_000
#: The offset is logged when it moved this much since it was last logged.
LOG_STEP_S = 0.005


class ClockSettings(Strict):
    """``[clock]`` of the fleet file (or a vehicle's override)."""

    #: Refuse offboard (and take-off) when ``|host - GPS|`` exceeds this, or when PX4 sent no
    #: GPS time within ``wait_s``. 0: never refuse (the offset is still measured and published).
    max_offset_s: float = DEFAULT_MAX_OFFSET_S
    #: How long the setup measures at most (SYSTEM_TIME at 10 Hz then): for a first estimate,
    #: and for one beyond the bound to come down (a late sample only makes it look larger).
    wait_s: float = 4.0
    #: ``host``: states are stamped, and ticks and freshness judged, on the host's clock;
    #: ``gps``: on the vehicle's GPS time (the host clock corrected by the measured offset).
    time_base: Literal["host", "gps"] = "host"

    def __post_init__(self) -> None:
        for name, low, high in (("max_offset_s", 0.0, 10.0), ("wait_s", 0.0, 600.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and low <= value <= high):
                raise msgspec.ValidationError(f"{name} must be in [{low:g}, {high:g}], got {value}")


def clock_refusal(offset_s: float | None, settings: ClockSettings) -> str | None:
    """Why offboard must be refused for this clock offset (None: it may fly)."""
    if settings.max_offset_s <= 0.0:
        return None
    if offset_s is None:
        return (f"no GPS time from PX4 (SYSTEM_TIME) within {settings.wait_s:g} s, so this "
                "host's clock cannot be checked against the fleet's: give the vehicle a GPS "
                "fix, or set [clock] max_offset_s = 0 if every host is synchronised "
                "otherwise (chrony, PTP)")
    if abs(offset_s) <= settings.max_offset_s:
        return None
    if settings.time_base == "gps":
        why = ("the GPS time base only corrects offsets within the bound (a larger one is a "
               "wrong clock, or a wrong GPS time)")
    else:
        why = ("other members would refuse or drop this vehicle's states (the consensus "
               f"tolerates {FUTURE_TOLERANCE_S * 1e3:.0f} ms between two members' clocks)")
    return (f"this host's clock is {offset_s * 1e3:+.0f} ms off the vehicle's GPS time, beyond "
            f"the bound of {settings.max_offset_s * 1e3:.0f} ms: {why}; synchronise the "
            "host clock (chrony or PTP) and start again")


class GpsClock:
    """``host - GPS`` from SYSTEM_TIME samples and TIMESYNC round trips (pure: no I/O)."""

    def __init__(self, window: int = WINDOW, bound_s: float = DEFAULT_MAX_OFFSET_S) -> None:
        self.bound_s = bound_s
        self._samples: deque[float] = deque(maxlen=window)
        self._rtts: deque[float] = deque(maxlen=window)
        self._suspect: list[float] = []
        #: SYSTEM_TIME samples refused (jumps), and restarts on a new time.
        self.refused = 0
        self.restarts = 0
        #: The offset the GPS time base runs on: the estimate while within the bound, else
        #: the last one that was (None until one was).
        self.base_offset_s: float | None = None

    @property
    def link_delay_s(self) -> float:
        """Half the fastest TIMESYNC round trip of the window (0 before any)."""
        return 0.5 * min(self._rtts) if self._rtts else 0.0

    @property
    def offset_s(self) -> float | None:
        """``host - GPS``, seconds (positive: the host is ahead); None until known."""
        if len(self._samples) < MIN_SAMPLES:
            return None
        return min(self._samples) - self.link_delay_s

    def on_system_time(self, time_unix_usec: int, receipt_s: float) -> str | None:
        """One SYSTEM_TIME received at host time ``receipt_s``; returns why it was refused
        (None: taken, or ignored as PX4's "no time yet")."""
        if time_unix_usec < EPOCH_2001_US:
            return None
        sample_s = receipt_s - time_unix_usec / 1e6
        if not math.isfinite(sample_s):
            return None
        if self._samples and abs(sample_s - min(self._samples)) > JUMP_S:
            if self._suspect and abs(sample_s - self._suspect[-1]) > JUMP_S:
                self._suspect.clear()
            self._suspect.append(sample_s)
            if len(self._suspect) >= RESTART_AFTER:
                self._samples.clear()
                self._samples.extend(self._suspect)
                self._suspect.clear()
                self.restarts += 1
                self._update_base()
                return None
            self.refused += 1
            return (f"GPS time jumped by {-(sample_s - min(self._samples)):+.3f} s against the "
                    "estimate: refused (the estimate keeps its value)")
        self._suspect.clear()
        self._samples.append(sample_s)
        self._update_base()
        return None

    def on_timesync_rtt(self, rtt_s: float) -> None:
        """The round trip of one of our TIMESYNC requests (PX4 answered it)."""
        if math.isfinite(rtt_s) and 0.0 <= rtt_s < 5.0:
            self._rtts.append(rtt_s)
            self._update_base()

    def _update_base(self) -> None:
        offset = self.offset_s
        if offset is not None and (self.bound_s <= 0.0 or abs(offset) <= self.bound_s):
            self.base_offset_s = offset


class ClockWatch:
    """Feeds a :class:`GpsClock` from the vehicle link (MAVSDK's ``mavlink_direct``): SYSTEM_TIME
    and TIMESYNC subscribed on MAVSDK's thread (one attribute update each, as the link does
    LOCAL_POSITION_NED), and our own TIMESYNC requests sent by :meth:`poll` once a second,
    stamped with the host's monotonic clock so that the reply gives the round trip."""

    def __init__(self, settings: ClockSettings, vehicle_sysid: int | None) -> None:
        self.settings = settings
        self.clock = GpsClock(bound_s=settings.max_offset_s)
        self.vehicle_sysid = vehicle_sysid or 1
        self.jumps = RateLimited(log, "gps_time_refused")
        self._pending: deque[int] = deque(maxlen=TIMESYNC_PENDING)
        self._next_request_s = 0.0
        self._plugin: Any = None
        self._handles: list[object] = []
        self._told: float | None = None
        self._restarts_told = 0

    def attach(self, plugin: Any) -> None:
        """Subscribe on MAVSDK's ``MavlinkDirect`` plugin (the link's, from
        :func:`companion.mavsdk_compat.direct_plugin`)."""
        self._plugin = plugin
        context = contextvars.copy_context()
        for name, handler in (("SYSTEM_TIME", self._on_system_time),
                              ("TIMESYNC", self._on_timesync)):
            def on_message(message: Any, _user: object, handler: Callable[..., None] = handler
                           ) -> None:
                context.run(self._guarded, handler, message.fields_json, message.system_id)
            self._handles.append(plugin.subscribe_message(name, on_message))

    def _guarded(self, handler: Callable[[str, int], None], fields_json: str, sysid: int) -> None:
        try:
            handler(fields_json, sysid)
        except Exception as exc:  # noqa: BLE001  on MAVSDK's thread: counted, the next one comes
            self.jumps.hit(why=f"undecodable: {type(exc).__name__}: {exc}"[:200])

    def _on_system_time(self, fields_json: str, sysid: int) -> None:
        receipt_s = time.time()
        if sysid != self.vehicle_sysid:
            return
        why = self.clock.on_system_time(int(json.loads(fields_json)["time_unix_usec"]), receipt_s)
        if why is not None:
            self.jumps.hit(why=why)

    def _on_timesync(self, fields_json: str, sysid: int) -> None:
        now_ns = time.monotonic_ns()
        f = json.loads(fields_json)
        ts1 = int(f["ts1"])
        if sysid != self.vehicle_sysid or int(f["tc1"]) == 0 or ts1 not in self._pending:
            return  # PX4's own request, or the reply to MAVSDK's
        self._pending.remove(ts1)
        self.clock.on_timesync_rtt((now_ns - ts1) / 1e9)

    def poll(self, send: Callable[[str, dict[str, Any]], None]) -> None:
        """Once a tick: send a TIMESYNC request when due (``send(name, fields)``), and log the
        offset when it moved :data:`LOG_STEP_S` or the estimate restarted."""
        now = time.monotonic()
        if now >= self._next_request_s:
            self._next_request_s = now + TIMESYNC_EVERY_S
            ts1 = time.monotonic_ns()
            self._pending.append(ts1)
            send("TIMESYNC", {"tc1": 0, "ts1": ts1, "target_system": self.vehicle_sysid,
                              "target_component": 1})
        self.jumps.poll()
        offset = self.clock.offset_s
        if self.clock.restarts != self._restarts_told:
            self._restarts_told = self.clock.restarts
            event(log, "clock_restarted", logging.ERROR, offset_ms=_ms(offset),
                  why=f"{RESTART_AFTER} consecutive GPS times agreed on a new offset; the GPS "
                  "time base keeps the last offset within the bound")
            self._told = offset
        elif offset is not None and (self._told is None or abs(offset - self._told) >= LOG_STEP_S):
            self._told = offset
            bad = self.settings.max_offset_s > 0.0 and abs(offset) > self.settings.max_offset_s
            event(log, "clock_offset", logging.ERROR if bad else logging.INFO,
                  offset_ms=_ms(offset), link_delay_ms=_ms(self.clock.link_delay_s),
                  bound_ms=_ms(self.settings.max_offset_s), time_base=self.settings.time_base,
                  why="host clock minus the vehicle's GPS time (SYSTEM_TIME, TIMESYNC)"
                  + ("; beyond the bound" if bad else ""))

    async def wait_known(self, send: Callable[[str, dict[str, Any]], None]) -> float | None:
        """Poll until the offset is known and within the bound, or ``wait_s`` passed; the
        offset, or None. An offset beyond the bound is measured on until the deadline: every
        sample a starved process received late only makes it look larger, so more samples
        can only bring it down to the truth (a loaded machine is not refused for its load)."""
        import asyncio

        def settled() -> bool:
            offset, bound = self.clock.offset_s, self.settings.max_offset_s
            return offset is not None and (bound <= 0.0 or abs(offset) <= bound)

        deadline = time.monotonic() + self.settings.wait_s
        while not settled() and time.monotonic() < deadline:
            self.poll(send)
            await asyncio.sleep(0.1)
        self.poll(send)
        return self.clock.offset_s

    def close(self) -> None:
        for handle in self._handles:
            self._plugin.unsubscribe_message(handle)
        self._handles.clear()


def _ms(value_s: float | None) -> float | None:
    return None if value_s is None else round(value_s * 1e3, 1)
