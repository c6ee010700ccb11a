"""Is this process still on the fleet's bus? Watches a Zenoh session's transports and says
``bus_lost`` the moment the link goes and ``bus_restored`` when it is back.

Connected means: at least one router, once a router has been seen (a fleet behind a router:
losing the router is losing the bus, even though peers that found each other through it keep
their direct links and go on hearing each other), else at least one peer (a peer mesh without
a router). Before the first link the state is "waiting",
not lost. What to do while lost is the caller's: the daemon keeps avoiding on what it last
heard (silent neighbours and obstacles are predicted with a growing radius until
``forget_s``); mission control marks a gap in its recording and names it in the summary.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import zenoh

from .logs import event

__all__ = ["BusLink", "DAEMON_POLL_S", "Outage"]

#: How often a daemon's link looks at its transports. What a daemon does while the bus is lost
#: does not wait for the poll (it avoids on what it last heard); the poll only tells. The
#: daemons of a process share one link and each polls it every tick, and listing the
#: transports of a session in a full peer mesh holds the GIL: at 16 vehicles it took 3 % of
#: the process's samples when done on every tick.
DAEMON_POLL_S = 0.2


@dataclass
class Outage:
    """One loss of the bus: wall-clock start and (once restored) end."""

    start_s: float
    end_s: float | None = None

    def describe(self, t0_s: float | None) -> str:
        """The outage in scenario time (from the go ``t0_s``), for a summary's faults."""
        start = f"t = {self.start_s - t0_s:.1f} s" if t0_s is not None else "before the go"
        length = f"for {self.end_s - self.start_s:.1f} s" if self.end_s else "until the end"
        return (f"bus lost at {start} {length}: only direct peer links (if any) carried "
                f"samples meanwhile; each vehicle's gaps_s says what was not heard")


@dataclass
class BusLink:
    session: zenoh.Session
    log: logging.Logger
    #: True while connected; None before the first link.
    connected: bool | None = None
    outages: list[Outage] = field(default_factory=list)
    #: A poll this soon after the last one answers from it (0: every poll looks).
    every_s: float = 0.0
    _had_router: bool = False
    _polled_s: float = -float("inf")

    def counts(self) -> tuple[int, int]:
        """Routers and peers this session has a transport to right now."""
        info = self.session.info
        return len(list(info.routers_zid())), len(list(info.peers_zid()))

    def poll(self, now_s: float | None = None) -> str | None:
        """Check the link; returns (and logs) ``"bus_lost"`` or ``"bus_restored"`` on a change."""
        now_s = time.time() if now_s is None else now_s
        if now_s - self._polled_s < self.every_s:
            return None
        self._polled_s = now_s
        routers, peers = self.counts()
        self._had_router = self._had_router or routers > 0
        up = routers > 0 if self._had_router else peers > 0
        if up == self.connected or (self.connected is None and not up):
            return None
        before, self.connected = self.connected, up
        if not up:
            self.outages.append(Outage(now_s))
            event(self.log, "bus_lost", logging.ERROR, routers=routers, peers=peers,
                  why="no router reachable" if self._had_router else "no peer reachable; "
                  "avoiding on what was last heard until it is forgotten")
            return "bus_lost"
        if before is False:
            self.outages[-1].end_s = now_s
            event(self.log, "bus_restored", routers=routers, peers=peers,
                  lost_for_s=round(now_s - self.outages[-1].start_s, 3))
            return "bus_restored"
        event(self.log, "bus_joined", routers=routers, peers=peers)
        return None
