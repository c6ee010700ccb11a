"""The delay proxy of the separate-hosts links (sim/delayproxy.py): every byte arrives intact
and in order, no earlier than the delay after it was sent, each way; a link whose far side is
unreachable is closed at once (so the connecting router retries). Loopback, free ports."""

from __future__ import annotations

import argparse
import asyncio
import logging
import time

import pytest

from sim.delayproxy import DelayProxy, Forward, parse_forward
from sim.ports import free_tcp_port

DELAY_S = 0.08


async def _echo(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    while data := await reader.read(65536):
        writer.write(data)
        await writer.drain()
    writer.close()


async def _through_proxy(target_port: int, proxy_port: int, payload: list[bytes]
                         ) -> tuple[bytes, list[float]]:
    proxy = DelayProxy([Forward("127.0.0.1", proxy_port, "127.0.0.1", target_port)], DELAY_S,
                       logging.getLogger("test.delay-proxy"))
    await proxy.start()
    try:
        reader, writer = await asyncio.open_connection("127.0.0.1", proxy_port)
        got, round_trips_s = b"", []
        for chunk in payload:
            sent = time.monotonic()
            writer.write(chunk)
            await writer.drain()
            want = len(got) + len(chunk)
            while len(got) < want:
                got += await asyncio.wait_for(reader.read(65536), 5.0)
            round_trips_s.append(time.monotonic() - sent)
        writer.close()
        return got, round_trips_s
    finally:
        await proxy.close()


def test_bytes_arrive_in_order_and_each_way_delayed() -> None:
    async def main() -> tuple[bytes, list[float]]:
        port = free_tcp_port()
        server = await asyncio.start_server(_echo, "127.0.0.1", port)
        async with server:
            return await _through_proxy(port, free_tcp_port(), payload)

    payload = [bytes([i]) * (1 + 1000 * i) for i in range(12)]
    got, round_trips_s = asyncio.run(main())
    assert got == b"".join(payload)
    # Out and back: the delay twice, never less (it is a floor; the machine only adds).
    assert min(round_trips_s) >= 2 * DELAY_S, round_trips_s


def test_an_unreachable_far_side_closes_the_link_at_once() -> None:
    async def main() -> bytes:
        proxy_port = free_tcp_port()
        proxy = DelayProxy([Forward("127.0.0.1", proxy_port, "127.0.0.1", free_tcp_port())],
                           DELAY_S, logging.getLogger("test.delay-proxy"))
        await proxy.start()
        try:
            reader, writer = await asyncio.open_connection("127.0.0.1", proxy_port)
            data = await asyncio.wait_for(reader.read(10), 5.0)  # EOF, not a hang
            writer.close()
            return data
        finally:
            await proxy.close()

    assert asyncio.run(main()) == b""


@pytest.mark.parametrize("text", ["7501=10.42.0.2:7447", "127.0.0.1:0=10.42.0.2:7447",
                                  "127.0.0.1:7501=10.42.0.2:70000", "127.0.0.1:7501"])
def test_a_bad_forward_is_refused_naming_the_form(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="LISTEN_HOST:PORT=TO_HOST:PORT"):
        parse_forward(text)
