"""``fleet-sim delay-proxy``: a TCP forwarder that holds every byte a fixed time, each way.

Why: the kernels here have no ``tc netem`` module, so link delay between hosts (network
namespaces, see :mod:`sim.netns`) is made in user space. A router on one host connects to a
local port of this proxy instead of the other host's router; each chunk read from either side
is written to the other side ``delay_s`` after it was read (order kept), so the round trip
through the link grows by ``2 * delay_s``. Packet loss is the kernel's job (iptables
``statistic`` rules, :mod:`sim.netns`), below this proxy, where TCP retransmits as on a
lossy radio.

A link whose far side cannot be reached (the other host's router is down) is closed at once,
so the connecting router retries as it would against a dead host. Runs until SIGTERM, SIGINT
or SIGHUP and exits 0; 2 for bad arguments or a port it cannot bind.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import re
import sys
from collections import deque
from dataclasses import dataclass

from companion.argtypes import bounded_float
from companion.logs import event, setup

from .router import STOP_SIGNALS
from .tether import parent_gone

__all__ = ["Forward", "parse_forward", "DelayProxy", "add_arguments", "main_from_args"]

CHUNK_BYTES = 65536
#: Chunks held per direction; beyond it the reader waits (TCP back-pressure, no unbounded queue).
MAX_QUEUED_CHUNKS = 4096
CONNECT_TIMEOUT_S = 3.0
_FORWARD = re.compile(r"^(?P<lhost>[0-9.]+):(?P<lport>\d+)=(?P<rhost>[0-9A-Za-z.-]+):(?P<rport>\d+)$")


@dataclass(frozen=True)
class Forward:
    """Listen on ``listen_host:listen_port``; forward each connection to ``to_host:to_port``."""

    listen_host: str
    listen_port: int
    to_host: str
    to_port: int

    def __str__(self) -> str:
        return f"{self.listen_host}:{self.listen_port}={self.to_host}:{self.to_port}"


def parse_forward(text: str) -> Forward:
    """``127.0.0.1:7501=10.42.0.2:7447`` (argparse type: exit 2 naming the flag otherwise)."""
    m = _FORWARD.match(text)
    if not m or not all(0 < int(m[p]) < 65536 for p in ("lport", "rport")):
        raise argparse.ArgumentTypeError(
            f"expected LISTEN_HOST:PORT=TO_HOST:PORT like 127.0.0.1:7501=10.42.0.2:7447, got {text!r}")
    return Forward(m["lhost"], int(m["lport"]), m["rhost"], int(m["rport"]))


class DelayProxy:
    """Every forward of one proxy process, with one fixed one-way delay."""

    def __init__(self, forwards: list[Forward], delay_s: float, log: logging.Logger) -> None:
        self.forwards, self.delay_s, self.log = forwards, delay_s, log
        self.servers: list[asyncio.Server] = []

    async def start(self) -> None:
        for fwd in self.forwards:
            self.servers.append(await asyncio.start_server(
                lambda r, w, f=fwd: self._link(f, r, w), fwd.listen_host, fwd.listen_port))
        event(self.log, "proxy_started", delay_ms=round(self.delay_s * 1000, 3),
              forwards=[str(f) for f in self.forwards])

    async def close(self) -> None:
        for server in self.servers:
            server.close()
        for server in self.servers:
            await server.wait_closed()

    async def _link(self, fwd: Forward, down_r: asyncio.StreamReader,
                    down_w: asyncio.StreamWriter) -> None:
        try:
            up_r, up_w = await asyncio.wait_for(
                asyncio.open_connection(fwd.to_host, fwd.to_port), CONNECT_TIMEOUT_S)
        except (TimeoutError, OSError) as exc:
            event(self.log, "proxy_link_refused", logging.WARNING, forward=str(fwd),
                  why=f"{fwd.to_host}:{fwd.to_port} unreachable ({exc or 'timeout'}); "
                  "closed, the connecting side retries")
            down_w.close()
            return
        event(self.log, "proxy_link_open", forward=str(fwd))
        pumps = [asyncio.ensure_future(self._pump(down_r, up_w)),
                 asyncio.ensure_future(self._pump(up_r, down_w))]
        done, pending = await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:  # one side went: the link is over both ways
            task.cancel()
        for writer in (up_w, down_w):
            writer.close()
        event(self.log, "proxy_link_closed", forward=str(fwd))

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Copy reader to writer, each chunk ``delay_s`` after it was read, in order."""
        loop = asyncio.get_running_loop()
        held: deque[tuple[float, bytes]] = deque()
        wake = asyncio.Event()
        room = asyncio.Event()
        room.set()

        async def send() -> None:
            while True:
                while not held:
                    wake.clear()
                    await wake.wait()
                due_s, data = held[0]
                if (wait_s := due_s - loop.time()) > 0:
                    await asyncio.sleep(wait_s)
                held.popleft()
                room.set()
                if not data:
                    return  # end of stream, after everything before it
                writer.write(data)
                await writer.drain()

        sender = asyncio.ensure_future(send())
        try:
            while True:
                await room.wait()
                try:
                    data = await reader.read(CHUNK_BYTES)
                except OSError:
                    data = b""
                held.append((loop.time() + self.delay_s, data))
                wake.set()
                if len(held) >= MAX_QUEUED_CHUNKS:
                    room.clear()
                if not data:
                    break
            await sender
        except (OSError, ConnectionError):
            pass
        finally:
            sender.cancel()


async def _serve(proxy: DelayProxy) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in STOP_SIGNALS:
        loop.add_signal_handler(sig, stop.set)
    await proxy.start()
    while not stop.is_set() and not parent_gone():
        try:
            await asyncio.wait_for(stop.wait(), 0.5)
        except TimeoutError:
            pass
    await proxy.close()
    event(proxy.log, "proxy_stopped")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--forward", type=parse_forward, action="append", required=True,
                        metavar="LISTEN_HOST:PORT=TO_HOST:PORT",
                        help="listen there and forward to that address (repeatable), e.g. "
                        "127.0.0.1:7501=10.42.0.2:7447")
    parser.add_argument("--delay-ms", type=bounded_float(0.0, 10_000.0), default=0.0,
                        help="one-way delay added in each direction, ms (default 0)")


def main_from_args(args: argparse.Namespace) -> int:
    log = setup("fleet-sim.delay-proxy")
    proxy = DelayProxy(args.forward, args.delay_ms / 1000.0, log)
    try:
        asyncio.run(_serve(proxy))
    except OSError as exc:
        print(f"fleet-sim delay-proxy: cannot listen: {exc}", file=sys.stderr)
        return 2
    return 0

