"""The airframe topology of README's "On a real airframe": each companion a Zenoh *client* of
its own airframe's router, the routers chained (A <- B <- C, each connecting to the previous).
A client's samples reach a client two routers away, in both directions, because routers
forward between each other and for their clients (for peers a router only introduces them).
Sessions are opened with the project's own config builder, secured as on a real fleet (mutual
TLS, every session with the fleet's access control: each client a vehicle publishing its own
keys); loopback, free ports."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from companion import pki
from companion.bus import zenoh_config
from companion.security import role_settings
from sim.ports import free_tcp_port

SAMPLES = 20
FLEET = "chain"
TO_LAST, TO_FIRST = f"fleet/{FLEET}/vehicles/0/state", f"fleet/{FLEET}/vehicles/1/state"


def _endpoint(port: int) -> str:
    return f"tls/127.0.0.1:{port}"


def _open(credentials: Path, role: str, mode: str, **endpoints: list[str]) -> zenoh.Session:
    return zenoh.open(zenoh_config(role_settings(credentials, role, **endpoints), mode, FLEET,
                                   [0, 1]))


def test_clients_of_chained_routers_hear_each_other(tmp_path: Path) -> None:
    pki.init_ca(tmp_path, FLEET, days=1.0)
    for role in ("router", "vehicle-0", "vehicle-1"):
        pki.issue(tmp_path, role, days=1.0)
    ports = [free_tcp_port() for _ in range(3)]
    routers = [_open(tmp_path, "router", "router", listen=[_endpoint(port)],
                     connect=[_endpoint(ports[i - 1])] if i else [])
               for i, port in enumerate(ports)]
    first = _open(tmp_path, "vehicle-0", "client", connect=[_endpoint(ports[0])])
    last = _open(tmp_path, "vehicle-1", "client", connect=[_endpoint(ports[-1])])
    heard: dict[str, list[bytes]] = {"first": [], "last": []}
    lock = threading.Lock()

    def keep(name: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                heard[name].append(sample.payload.to_bytes())
        return on_sample

    subs = [first.declare_subscriber(TO_FIRST, keep("first")),
            last.declare_subscriber(TO_LAST, keep("last"))]
    try:
        deadline = time.monotonic() + 10.0  # routes settle; then every sample must arrive
        while time.monotonic() < deadline:
            first.put(TO_LAST, b"probe")
            last.put(TO_FIRST, b"probe")
            time.sleep(0.1)
            with lock:
                if heard["first"] and heard["last"]:
                    break
        with lock:
            for samples in heard.values():
                samples.clear()
        for i in range(SAMPLES):
            first.put(TO_LAST, b"%d" % i)
            last.put(TO_FIRST, b"%d" % i)
            time.sleep(0.02)
        time.sleep(1.0)
        with lock:
            got = {k: list(v) for k, v in heard.items()}
    finally:
        for sub in subs:
            sub.undeclare()
        for session in (first, last, *reversed(routers)):
            session.close()
    expected = [b"%d" % i for i in range(SAMPLES)]
    assert got == {"first": expected, "last": expected}
