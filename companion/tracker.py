"""An external tracker: obstacle tracks from another process (a ground radar, a camera tracker).

``python -m companion.tracker --fleet NAME --connect tls/HOST:7447 --credentials DIR
(--csv FILE | --udp PORT)`` reads one obstacle per line and publishes it as an
:class:`~companion.schema.ObstacleTrack` on ``fleet/<fleet>/obstacles/<id>``, with the
``tracker`` role's certificate (``companion pki issue tracker``): the access control lets that
role put obstacle tracks and nothing else (no state, no command, no mission go, no token).

A line (CSV, or one UDP datagram of one or more lines)::

    id,t_s,north_m,east_m,down_m,vn_mps,ve_mps,vd_mps,radius_m[,source]

in the fleet's NED frame (metres, m/s); ``t_s`` is the measurement's wall-clock time
(empty: now); ``source`` defaults to ``tracker``. A CSV file is replayed on its own times
(``t_s`` relative to its first line when they are small, i.e. below 1e9). Bad lines (not
finite, a radius not positive or above 10 km, a speed above 350 m/s, an id that is no key
chunk, a time in the future) are refused and counted, never published. Each obstacle is
published at most ``--max-hz`` (default 20): a feed faster than that (a radar at 10 kHz) is
thinned here, and every companion's view refuses more than 100 tracks a second of one
obstacle anyway (:data:`companion.fleetview.OBSTACLE_MIN_INTERVAL_S`).
"""

from __future__ import annotations

import argparse
import logging
import math
import re
import socket
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from .logs import RateLimited, event, setup
from .schema import SCHEMA_VERSION, ObstacleTrack

__all__ = ["FIELDS", "Tracker", "parse_line"]

log = logging.getLogger("companion.tracker")

FIELDS = ("id", "t_s", "north_m", "east_m", "down_m", "vn_mps", "ve_mps", "vd_mps", "radius_m")
_KEY_CHUNK = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
RADIUS_MAX_M = 1e4
SPEED_MAX_MPS = 350.0
#: A measurement stamped further ahead than this is refused (the receivers would refuse it).
FUTURE_S = 0.05
#: ``t_s`` below this in a CSV file is seconds since the file's start, not a wall-clock time.
RELATIVE_BELOW_S = 1e9


class BadLine(ValueError):
    """A feed line that is not published (the message says why)."""


def parse_line(line: str, now_s: float) -> ObstacleTrack:
    """One feed line as a track (``t_s`` empty: ``now_s``); :class:`BadLine` says why not."""
    cells = [c.strip() for c in line.split(",")]
    if len(cells) not in (len(FIELDS), len(FIELDS) + 1):
        raise BadLine(f"expected {len(FIELDS)} or {len(FIELDS) + 1} fields "
                      f"({','.join(FIELDS)}[,source]), got {len(cells)}")
    ident, source = cells[0], cells[9] if len(cells) > 9 else "tracker"
    if not _KEY_CHUNK.match(ident):
        raise BadLine(f"id {ident[:40]!r} is no key chunk (letters, digits, '_', '.', '-')")
    try:
        t_s = float(cells[1]) if cells[1] else now_s
        values = [float(c) for c in cells[2:9]]
    except ValueError as exc:
        raise BadLine(f"not a number: {exc}") from None
    if not all(math.isfinite(v) for v in (t_s, *values)):
        raise BadLine("a number is not finite")
    n, e, d, vn, ve, vd, radius = values
    if not 0.0 < radius <= RADIUS_MAX_M:
        raise BadLine(f"radius_m {radius:g} outside (0, {RADIUS_MAX_M:g}]")
    if math.hypot(vn, ve, vd) > SPEED_MAX_MPS:
        raise BadLine(f"speed {math.hypot(vn, ve, vd):.0f} m/s above {SPEED_MAX_MPS:g}")
    if t_s > now_s + FUTURE_S:
        raise BadLine(f"measured {t_s - now_s:.2f} s in the future")
    return ObstacleTrack(SCHEMA_VERSION, ident, t_s, (n, e, d), (vn, ve, vd), radius, source[:32])


class Tracker:
    """Lines in, rate-limited tracks out through ``put(key, track)``."""

    def __init__(self, fleet: str, put: Callable[[str, ObstacleTrack], None],
                 max_hz: float = 20.0) -> None:
        self.fleet, self.put, self.min_interval_s = fleet, put, 1.0 / max_hz
        self._last: dict[str, float] = {}
        self.counts: Counter[str] = Counter()
        self.bad = RateLimited(log, "tracker_line_refused")
        self.thinned = RateLimited(log, "tracker_thinned")

    def feed(self, line: str, now_s: float) -> ObstacleTrack | None:
        """Publish one line's track unless it is bad or too soon after the last of its id."""
        if not line.strip() or line.lstrip().startswith("#") or line.startswith("id,"):
            return None
        try:
            track = parse_line(line, now_s)
        except BadLine as exc:
            self.counts["refused"] += 1
            self.bad.hit(why=str(exc), line=line[:80])
            return None
        if track.t_meas_s - self._last.get(track.id, -math.inf) < self.min_interval_s:
            self.counts["thinned"] += 1
            self.thinned.hit(id=track.id, why=f"more than {1.0 / self.min_interval_s:g} tracks "
                             "a second of one obstacle")
            return None
        self._last[track.id] = track.t_meas_s
        self.put(f"fleet/{self.fleet}/obstacles/{track.id}", track)
        self.counts["published"] += 1
        return track


def replay_csv(lines: Iterable[str], tracker: Tracker, stop: Callable[[], bool],
               clock: Callable[[], float] = time.time,
               sleep: Callable[[float], None] = time.sleep) -> None:
    """Feed a CSV file on its own times: relative times (< 1e9) from the first line's."""
    start_s: float | None = None
    first_t: float | None = None
    for line in lines:
        if stop():
            return
        cells = line.split(",")
        try:
            t = float(cells[1]) if len(cells) > 1 and cells[1].strip() else None
        except ValueError:
            t = None
        if t is not None and t < RELATIVE_BELOW_S:
            start_s = clock() if start_s is None else start_s
            first_t = t if first_t is None else first_t
            sleep(max(0.0, start_s + (t - first_t) - clock()))
            cells[1] = repr(start_s + (t - first_t))
            line = ",".join(cells)
        tracker.feed(line, clock())


def udp_lines(port: int, stop: Callable[[], bool], host: str = "127.0.0.1") -> Iterator[str]:
    """Lines of the datagrams arriving on ``host:port`` (each may hold several lines)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, port))
        sock.settimeout(0.2)
        while not stop():
            try:
                data = sock.recv(65535)
            except TimeoutError:
                continue
            yield from data.decode("utf-8", "replace").splitlines()


def main(argv: list[str] | None = None) -> int:
    import signal
    import threading

    import zenoh

    from .bus import zenoh_config
    from .schema import encode
    from .security import add_credential_arguments, role_settings

    parser = argparse.ArgumentParser(prog="python -m companion.tracker", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fleet", required=True, help="the fleet whose obstacles these are")
    parser.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                        help="the fleet's router, e.g. tls/127.0.0.1:7447")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--csv", type=Path, help="replay this file (id,t_s,north_m,...)")
    source.add_argument("--udp", type=int, metavar="PORT", help="read lines from UDP PORT")
    parser.add_argument("--udp-host", default="127.0.0.1", help="address to bind (127.0.0.1)")
    parser.add_argument("--max-hz", type=float, default=20.0,
                        help="publish each obstacle at most this often (default 20)")
    add_credential_arguments(parser)
    args = parser.parse_args(argv)
    setup("companion.tracker")
    if not 0.0 < args.max_hz <= 100.0:
        print("companion.tracker: --max-hz must be in (0, 100]", file=sys.stderr)
        return 2
    settings = role_settings(args.credentials, "tracker", mode="client", connect=args.connect,
                             airspace=args.airspace)
    session = zenoh.open(zenoh_config(settings, None, args.fleet, [], args.admit))
    stopped = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopped.set())
    tracker = Tracker(args.fleet, lambda key, track: session.put(key, encode(track)), args.max_hz)
    event(log, "tracker_started", fleet=args.fleet, source=str(args.csv or f"udp:{args.udp}"))
    try:
        if args.csv is not None:
            with args.csv.open() as lines:
                replay_csv(lines, tracker, stopped.is_set)
        else:
            for line in udp_lines(args.udp, stopped.is_set, args.udp_host):
                tracker.feed(line, time.time())
    finally:
        tracker.bad.flush()
        tracker.thinned.flush()
        event(log, "tracker_stopped", **dict(tracker.counts))
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
