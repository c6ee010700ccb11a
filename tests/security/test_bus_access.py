"""Who may join the fleet bus and publish what: real Zenoh sessions with real certificates.

Each test first proves the path works (an allowed sample arrives), then sends the forbidden
ones followed by an allowed marker on the same session: the marker arriving while the
forbidden samples did not shows they were dropped, not just slow."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from companion import pki
from sim.ports import free_tcp_port

from .conftest import FLEET, Inbox, Sessions

F = f"fleet/{FLEET}"


def _no_forged(inbox: Inbox, sender: zenoh.Session, allowed: tuple[str, bytes],
               forged: list[tuple[str, bytes]]) -> None:
    assert inbox.wait_for(allowed, lambda: sender.put(*allowed)), "the allowed path never worked"
    for _ in range(10):
        for key, data in forged:
            sender.put(key, data)
    marker = (allowed[0], b"marker")
    assert inbox.wait_for(marker, lambda: sender.put(*marker))
    leaked = [item for item in inbox.got if item in forged]
    assert leaked == []


@pytest.mark.parametrize("path", ["through the router", "straight to a peer"])
def test_vehicle_3_cannot_publish_or_declare_itself_as_vehicle_1(sessions: Sessions,
                                                                 authority: Path, router: str,
                                                                 path: str) -> None:
    peer_endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    # Straight to a peer: no router anywhere, so only the peer's own access control is left.
    rx = sessions.role(authority, "vehicle-0", mode="peer",
                       connect=[router] if path == "through the router" else [],
                       listen=[peer_endpoint])
    inbox = Inbox(rx, f"{F}/**")
    alive: list[str] = []
    rx.liveliness().declare_subscriber(f"{F}/alive/*", lambda s: alive.append(str(s.key_expr)))
    via = router if path == "through the router" else peer_endpoint
    v3 = sessions.role(authority, "vehicle-3", mode="client" if via == router else "peer",
                       connect=[via])
    tokens = [v3.liveliness().declare_token(f"{F}/alive/1"),
              v3.liveliness().declare_token(f"{F}/alive/3")]
    _no_forged(inbox, v3, (f"{F}/vehicles/3/state", b"own"),
               [(f"{F}/vehicles/1/state", b"forged"), (f"{F}/vehicles/1/decision", b"forged"),
                (f"{F}/mission", b"forged"), (f"{F}/obstacles/ghost", b"forged")])
    assert alive == [f"{F}/alive/3"]
    del tokens


@pytest.mark.parametrize("path", ["through the router", "straight to a peer"])
def test_in_an_airspace_admitted_fleets_hear_each_other_and_ids_and_fleets_stay_bound(
        sessions: Sessions, authority: Path, airspace_fleets: dict[str, Path], path: str) -> None:
    """Three fleets of one authority (README "Security", airspace): vehicle 3 of fleet
    ``other`` (admitted) reaches fleet ``sec``'s vehicle 0 as itself, but never as vehicle 1 of
    either fleet, never as vehicle 3 of ``sec`` (its certificate's fleet is ``other``), never as
    mission control or tracker; vehicle 3 of fleet ``intruder`` (same authority, not admitted)
    gets nothing through, and replay only under a ``replay-`` name."""
    router = f"tls/127.0.0.1:{free_tcp_port()}"
    sessions.role(authority, "router", mode="router", listen=[router], airspace=True,
                  admit=["other"])
    peer_endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    rx = sessions.role(authority, "vehicle-0", mode="peer", listen=[peer_endpoint], airspace=True,
                       connect=[router] if path == "through the router" else [], admit=["other"])
    inbox = Inbox(rx, "fleet/**")
    via = router if path == "through the router" else peer_endpoint
    mode = "client" if via == router else "peer"

    def as_fleet(fleet: str, role: str) -> zenoh.Session:
        return sessions.role(airspace_fleets[fleet], role, mode=mode, connect=[via],
                             airspace=True, fleet=fleet, admit=["sec"], ca_from=authority)

    v3 = as_fleet("other", "vehicle-3")
    _no_forged(inbox, v3, ("fleet/other/vehicles/3/state", b"own"),
               [("fleet/other/vehicles/1/state", b"forged"), (f"{F}/vehicles/1/state", b"forged"),
                (f"{F}/vehicles/3/state", b"forged as sec's vehicle 3"),
                ("fleet/other/mission", b"forged"), (f"{F}/obstacles/ghost", b"forged")])
    intruder = [as_fleet("intruder", "vehicle-3"), as_fleet("intruder", "mission")]
    replay = sessions.role(authority, "replay", mode=mode, connect=[via], airspace=True,
                           admit=["other"])
    refused = [(intruder[0], ("fleet/intruder/vehicles/3/state", b"not admitted")),
               (intruder[1], ("fleet/intruder/mission", b"not admitted")),
               (replay, ("fleet/replayed/vehicles/1/state", b"old")),
               (replay, ("fleet/other/vehicles/1/state", b"old")),
               (replay, (f"{F}/vehicles/1/state", b"old"))]
    replayed = ("fleet/replay-old/vehicles/1/state", b"old")
    assert inbox.wait_for(replayed, lambda: replay.put(*replayed))
    for _ in range(10):
        for session, (key, data) in refused:
            session.put(key, data)
    marker = ("fleet/other/vehicles/3/state", b"marker 2")
    assert inbox.wait_for(marker, lambda: v3.put(*marker))
    assert [item for item in inbox.got if item in [r for _, r in refused]] == []


def test_monitor_receives_everything_and_publishes_nothing(sessions: Sessions, authority: Path,
                                                           router: str) -> None:
    v1 = sessions.role(authority, "vehicle-1", connect=[router])
    watcher = Inbox(sessions.role(authority, "monitor", connect=[router]), f"{F}/**")
    own = (f"{F}/vehicles/1/state", b"v1")
    assert watcher.wait_for(own, lambda: v1.put(*own))  # read only, but it does read
    # the operator's commands and the vehicles' answers too (the monitor shows them)
    mission = sessions.role(authority, "mission", connect=[router])
    command, answer = (f"{F}/command", b"hold"), (f"{F}/vehicles/1/ack", b"accepted")
    assert watcher.wait_for(command, lambda: mission.put(*command))
    assert watcher.wait_for(answer, lambda: v1.put(*answer))
    monitor = sessions.role(authority, "monitor", connect=[router])
    inbox = Inbox(sessions.role(authority, "vehicle-0", connect=[router]), f"{F}/**")
    assert inbox.wait_for(own, lambda: v1.put(*own))
    forged = [(f"{F}/vehicles/1/state", b"monitor"), (f"{F}/mission", b"monitor"),
              (f"{F}/obstacles/ghost", b"monitor"), (f"{F}/command", b"monitor"),
              (f"{F}/vehicles/1/ack", b"monitor")]
    for _ in range(10):
        for key, data in forged:
            monitor.put(key, data)
    marker = (own[0], b"marker")
    assert inbox.wait_for(marker, lambda: v1.put(*marker))
    assert [item for item in inbox.got if item in forged] == []


def test_tracker_cannot_send_a_mission_go_and_mission_control_can(sessions: Sessions,
                                                                  authority: Path,
                                                                  router: str) -> None:
    inbox = Inbox(sessions.role(authority, "vehicle-0", connect=[router]), f"{F}/**")
    tracker = sessions.role(authority, "tracker", connect=[router])
    _no_forged(inbox, tracker, (f"{F}/obstacles/o1", b"track"),
               [(f"{F}/mission", b"tracker go"), (f"{F}/vehicles/1/state", b"tracker")])
    mission = sessions.role(authority, "mission", connect=[router])
    go = (f"{F}/mission", b"go")
    assert inbox.wait_for(go, lambda: mission.put(*go))


def test_replay_publishes_only_under_a_replay_name(sessions: Sessions, authority: Path,
                                                  router: str) -> None:
    """Only under ``fleet/replay-*/``, which no live fleet may admit: not into the live fleet,
    and not as another fleet either (the probe of issue 24: forged states and a ghost
    obstacle as ``fleet/other/...``, which companions avoided)."""
    inbox = Inbox(sessions.role(authority, "monitor", connect=[router]), "fleet/**")
    replay = sessions.role(authority, "replay", connect=[router])
    _no_forged(inbox, replay, ("fleet/replay-sec/vehicles/1/state", b"old"),
               [(f"{F}/vehicles/1/state", b"replayed into the live fleet"),
                (f"{F}/mission", b"replayed go"),
                ("fleet/other/vehicles/1/state", b"forged as another fleet"),
                ("fleet/other/obstacles/ghost", b"ghost as another fleet"),
                ("fleet/replayed/vehicles/1/state", b"not a replay- name")])


def _tls_without_certificate(authority: Path, router: str) -> zenoh.Config:
    config = zenoh.Config()
    for key, value in (("mode", "peer"), ("scouting/multicast/enabled", False),
                       ("connect/endpoints", [router]), ("listen/endpoints", []),
                       ("transport/link/tls/root_ca_certificate", str(authority / pki.CA_CERT))):
        config.insert_json5(key, json.dumps(value))
    return config


def _plain_tcp(router: str) -> zenoh.Config:
    config = zenoh.Config()
    for key, value in (("mode", "peer"), ("scouting/multicast/enabled", False),
                       ("connect/endpoints", [router.replace("tls/", "tcp/")]),
                       ("listen/endpoints", [])):
        config.insert_json5(key, json.dumps(value))
    return config


@pytest.mark.parametrize("intruder", ["plain tcp", "tls without a certificate"])
def test_a_process_without_credentials_can_neither_receive_nor_publish(
        sessions: Sessions, authority: Path, router: str, intruder: str) -> None:
    # Peer mode opens without a link (it keeps trying), so the intruder gets every chance.
    config = _plain_tcp(router) if intruder == "plain tcp" else _tls_without_certificate(authority, router)
    _shut_out(sessions, authority, router, lambda: sessions.open(config))


def _shut_out(sessions: Sessions, authority: Path, router: str,
              open_spy: Callable[[], zenoh.Session]) -> None:
    """While vehicle 1 really flies, the spy hears none of it and none of its puts arrive."""
    v1 = sessions.role(authority, "vehicle-1", connect=[router])
    inbox = Inbox(sessions.role(authority, "vehicle-0", connect=[router]), f"{F}/**")
    own = (f"{F}/vehicles/1/state", b"v1")
    assert inbox.wait_for(own, lambda: v1.put(*own))
    spy = open_spy()
    heard = Inbox(spy, "**")
    forged = (f"{F}/vehicles/1/state", b"intruder")
    for _ in range(40):
        spy.put(*forged)
        v1.put(*own)
    marker = (own[0], b"marker")
    assert inbox.wait_for(marker, lambda: v1.put(*marker), timeout_s=3.0)
    assert forged not in inbox.got
    assert [item for item in heard.got if item != forged] == []  # only its own, delivered locally


@pytest.mark.parametrize("which", ["another authority", "expired"])
def test_a_foreign_or_expired_certificate_is_refused(sessions: Sessions, authority: Path,
                                                    foreign: Path, expired: Path, router: str,
                                                    which: str) -> None:
    directory = foreign if which == "another authority" else expired
    # It trusts our authority (so only its own certificate can be what is refused).
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        sessions.role(directory, "vehicle-1", connect=[router], ca_from=authority)
    # As a peer it opens, but hears nothing and nothing it says arrives.
    _shut_out(sessions, authority, router, lambda: sessions.role(
        directory, "vehicle-1", mode="peer", connect=[router], ca_from=authority))


def test_a_session_without_a_member_list_still_opens_and_receives(sessions: Sessions,
                                                                  authority: Path,
                                                                  router: str) -> None:
    """A replay or a monitor given no fleet file knows no vehicles: its ACL still loads."""
    from companion.bus import zenoh_config

    from .conftest import settings
    watcher = sessions.open(zenoh_config(settings(authority, "monitor", connect=[router]),
                                         "client", "", None))
    inbox = Inbox(watcher, f"{F}/**")
    v1 = sessions.role(authority, "vehicle-1", connect=[router])
    own = (f"{F}/vehicles/1/state", b"v1")
    assert inbox.wait_for(own, lambda: v1.put(*own))
