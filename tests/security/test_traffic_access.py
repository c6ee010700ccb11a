"""Who may publish obstacle tracks: a vehicle only its ADS-B traffic (``obstacles/adsb-*``), an
external tracker (companion.tracker, the ``tracker`` role) obstacle tracks and nothing else.
Real Zenoh sessions and certificates, as in test_bus_access."""

from __future__ import annotations

import time
from pathlib import Path

from companion.schema import decode, encode
from companion.tracker import Tracker

from .conftest import Inbox, Sessions
from .test_bus_access import FLEET, F, _no_forged


def test_a_vehicle_publishes_adsb_traffic_and_no_other_obstacle(sessions: Sessions,
                                                                 authority: Path,
                                                                 router: str) -> None:
    inbox = Inbox(sessions.role(authority, "vehicle-0", connect=[router]), f"{F}/**")
    v3 = sessions.role(authority, "vehicle-3", connect=[router])
    _no_forged(inbox, v3, (f"{F}/obstacles/adsb-abc123", b"heard"),
               [(f"{F}/obstacles/o1", b"forged"), (f"{F}/obstacles/adsb", b"forged"),
                (f"{F}/obstacles/radar-adsb-1", b"forged")])


def test_the_tracker_example_publishes_obstacles_and_nothing_else(sessions: Sessions,
                                                                 authority: Path,
                                                                 router: str) -> None:
    inbox = Inbox(sessions.role(authority, "vehicle-0", connect=[router]), f"{F}/**")
    session = sessions.role(authority, "tracker", connect=[router])
    tracker = Tracker(FLEET, lambda key, track: session.put(key, encode(track)), max_hz=100.0)
    now = 1_000.0
    sent = []
    for k in range(200):  # until one has arrived: the first puts can be lost
        track = tracker.feed(f"radar-1,{now + k * 0.02},1,2,-30,0,5,0,4.5", now + 1.0 + k)
        sent.append((f"{F}/obstacles/radar-1", encode(track)))
        time.sleep(0.05)
        if any(item in inbox.got for item in sent):
            break
    assert any(item in inbox.got for item in sent), "the tracker's tracks never arrived"
    got = decode(next(data for key, data in inbox.got if key == f"{F}/obstacles/radar-1"))
    assert got.id == "radar-1" and got.radius_m == 4.5 and got.source == "tracker"
    # The same credential, anything but an obstacle track: refused by the access control.
    _no_forged(inbox, session, (f"{F}/obstacles/radar-2", b"track"),
               [(f"{F}/mission", b"go"), (f"{F}/command", b"land"),
                (f"{F}/vehicles/0/state", b"state"), (f"{F}/vehicles/0/ack", b"ack")])
    alive: list[str] = []
    rx = sessions.role(authority, "vehicle-1", connect=[router])
    subscriber = rx.liveliness().declare_subscriber(f"{F}/alive/*",
                                                    lambda s: alive.append(str(s.key_expr)))
    own = sessions.role(authority, "vehicle-3", connect=[router]).liveliness().declare_token(
        f"{F}/alive/3")  # proves the path: this one must arrive
    token = session.liveliness().declare_token(f"{F}/alive/0")
    marker = (f"{F}/obstacles/radar-2", b"marker 2")
    assert inbox.wait_for(marker, lambda: session.put(*marker))
    deadline = time.monotonic() + 5.0
    while f"{F}/alive/3" not in alive and time.monotonic() < deadline:
        time.sleep(0.05)
    assert alive == [f"{F}/alive/3"]
    del token, own, subscriber
