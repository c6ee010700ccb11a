"""Losing the bus is said at once (bus_lost) and its return too (bus_restored), with outages
kept for the summary; before the first link nothing is "lost"."""

from __future__ import annotations

import logging

from companion.buslink import BusLink


class FakeInfo:
    def __init__(self) -> None:
        self.routers: list[str] = []
        self.peers: list[str] = []

    def routers_zid(self) -> list[str]:
        return self.routers

    def peers_zid(self) -> list[str]:
        return self.peers


class FakeSession:
    def __init__(self) -> None:
        self.info = FakeInfo()


def test_router_loss_and_return_are_events_with_their_times(caplog) -> None:
    session = FakeSession()
    link = BusLink(session, logging.getLogger("test"))  # type: ignore[arg-type]
    assert link.poll(1.0) is None and link.connected is None  # waiting, not lost
    session.info.routers, session.info.peers = ["r"], ["a", "b"]
    assert link.poll(2.0) is None and link.connected
    session.info.routers = []  # peers that still reach each other do not make up for it
    with caplog.at_level(logging.INFO):
        assert link.poll(5.0) == "bus_lost"
        assert link.poll(5.1) is None  # said once
        session.info.routers = ["r2"]
        assert link.poll(8.5) == "bus_restored"
    assert [(o.start_s, o.end_s) for o in link.outages] == [(5.0, 8.5)]
    assert [r.getMessage() for r in caplog.records] == ["bus_lost", "bus_restored"]
    assert link.outages[0].describe(4.0).startswith("bus lost at t = 1.0 s for 3.5 s")


def test_a_poll_right_after_another_answers_from_it() -> None:
    """The daemons of a process poll one shared link each tick: one look per ``every_s``."""
    session = FakeSession()
    session.info.peers = ["a"]
    link = BusLink(session, logging.getLogger("test"), every_s=0.2)  # type: ignore[arg-type]
    link.poll(1.0)
    session.info.peers = []
    assert link.poll(1.1) is None and link.connected  # not looked again
    assert link.poll(1.25) == "bus_lost"


def test_a_peer_mesh_without_router_is_lost_when_no_peer_is_left() -> None:
    session = FakeSession()
    link = BusLink(session, logging.getLogger("test"))  # type: ignore[arg-type]
    session.info.peers = ["a"]
    link.poll(1.0)
    session.info.peers = []
    assert link.poll(2.0) == "bus_lost"
    assert "until the end" in link.outages[0].describe(0.0)
