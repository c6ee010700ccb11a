"""The airframe topology of README's "On a real airframe": each companion a Zenoh *client* of
its own airframe's router, the routers chained (A <- B <- C, each connecting to the previous).
A client's samples reach a client two routers away, in both directions, because routers
forward between each other and for their clients (for peers a router only introduces them).
Sessions are opened with the project's own config builder; loopback, free ports."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from companion.bus import zenoh_config
from companion.config import ZenohSettings
from sim.ports import free_tcp_port

SAMPLES = 20


def _endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def test_clients_of_chained_routers_hear_each_other() -> None:
    ports = [free_tcp_port() for _ in range(3)]
    routers = [zenoh.open(zenoh_config(ZenohSettings(
        listen=[_endpoint(port)], connect=[_endpoint(ports[i - 1])] if i else []), mode="router"))
        for i, port in enumerate(ports)]
    first, last = (zenoh.open(zenoh_config(ZenohSettings(mode="client",
                                                         connect=[_endpoint(port)])))
                   for port in (ports[0], ports[-1]))
    heard: dict[str, list[bytes]] = {"first": [], "last": []}
    lock = threading.Lock()

    def keep(name: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            with lock:
                heard[name].append(sample.payload.to_bytes())
        return on_sample

    subs = [first.declare_subscriber("fleet/chain/to_first", keep("first")),
            last.declare_subscriber("fleet/chain/to_last", keep("last"))]
    try:
        deadline = time.monotonic() + 10.0  # routes settle; then every sample must arrive
        while time.monotonic() < deadline:
            first.put("fleet/chain/to_last", b"probe")
            last.put("fleet/chain/to_first", b"probe")
            time.sleep(0.1)
            with lock:
                if heard["first"] and heard["last"]:
                    break
        with lock:
            for samples in heard.values():
                samples.clear()
        for i in range(SAMPLES):
            first.put("fleet/chain/to_last", b"%d" % i)
            last.put("fleet/chain/to_first", b"%d" % i)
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
