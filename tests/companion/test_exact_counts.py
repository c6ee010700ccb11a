"""Counts in the logs are exact, and numbers in log lines are short: a burst of thousands of
garbage payloads within one interval ends in a line carrying its true total (it used to leave
``count: 1``), and a hostile 1e300 position makes a refusal of a few words, not 300 digits."""

from __future__ import annotations

import asyncio
import logging

from companion.bus import Bus
from companion.config import ZenohSettings
from companion.logs import RateLimited, num
from companion.plausibility import Plausibility
from companion.schema import SCHEMA_VERSION, VehicleState
from sim.ports import free_tcp_port

BURST = 10_000


def _lines(caplog, name: str) -> list[dict]:
    return [r.fields for r in caplog.records if r.getMessage() == name]  # type: ignore[attr-defined]


def test_a_burst_within_one_interval_is_told_in_full_when_due_and_at_the_end(caplog, monkeypatch):
    caplog.set_level(logging.WARNING)
    clock = [100.0]
    monkeypatch.setattr("companion.logs.time.monotonic", lambda: clock[0])
    counter = RateLimited(logging.getLogger("test.counts"), "dropped", interval_s=5.0)
    for i in range(BURST):
        counter.hit(key=f"k{i}")
    assert [f["count"] for f in _lines(caplog, "dropped")] == [1]  # rate limited, not lost:
    counter.poll()
    assert len(_lines(caplog, "dropped")) == 1  # not due yet
    clock[0] += 5.0
    counter.poll()  # due: the rest, told without a new hit
    assert _lines(caplog, "dropped")[-1] == {"count": BURST, "new": BURST - 1, "key": f"k{BURST - 1}"}
    counter.hit(3)
    counter.flush()  # at shutdown: whatever is untold, at once
    counter.flush()  # and nothing twice
    assert [(f["count"], f["new"]) for f in _lines(caplog, "dropped")] == [
        (1, 1), (BURST, BURST - 1), (BURST + 3, 3)]


async def test_a_companions_bus_logs_the_exact_number_of_garbage_payloads_it_dropped(caplog):
    caplog.set_level(logging.WARNING)
    loop = asyncio.get_running_loop()
    port = free_tcp_port()
    rx = Bus.open(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"], insecure=True), "t", loop)
    tx = Bus.open(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], insecure=True), "t", loop)
    got: list[VehicleState] = []
    marker = VehicleState(SCHEMA_VERSION, 1, 1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                          (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, "OFFBOARD", True, 0, "flying")
    try:
        rx.subscribe(rx.keys.state("*"), lambda key, p: got.append(p))
        key = tx.keys.state(1)
        for _ in range(100):  # wait until the route exists
            tx.put(key, marker)
            await asyncio.sleep(0.02)
            if got:
                break
        for i in range(BURST):
            tx.put_raw(key, b"\xff garbage %d" % i)
        tx.put(key, marker)
        for _ in range(500):
            await asyncio.sleep(0.02)
            if len(got) >= 2 and rx.bad.count + rx.bridge.dropped.count >= BURST:
                break
    finally:
        tx.close()
        rx.close()
    dropped = rx.bad.count + rx.bridge.dropped.count
    assert dropped == BURST  # all of them, ignored as garbage or dropped as backlog
    ignored, backlog = _lines(caplog, "bad_payload_ignored"), _lines(caplog, "bus_backlog_dropped")
    # The last line of each count is its exact total (closing the bus tells what was untold).
    assert (ignored[-1]["count"] if ignored else 0) == rx.bad.count
    assert (backlog[-1]["count"] if backlog else 0) == rx.bridge.dropped.count


def test_a_refusal_of_a_far_away_position_is_a_short_line():
    gate = Plausibility(v_max_mps=10.0, accel_max_mps2=(3.0, 3.0, 3.0), fleet="f")
    state = VehicleState(SCHEMA_VERSION, 1, 1.0, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0),
                         (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, "OFFBOARD", True, 0, "flying")
    assert gate.check(state) is None
    far = VehicleState(SCHEMA_VERSION, 1, 1.5, (1e300, 0.0, -10.0), (0.0, 0.0, 0.0),
                       (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1, "OFFBOARD", True, 0, "flying")
    why = gate.check(far)
    assert why is not None and "1e+300 m from where it could be" in why and len(why) < 100, why
    fast = VehicleState(SCHEMA_VERSION, 2, 1.0, (0.0, 0.0, -10.0), (1e300, 0.0, 0.0),
                        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 2, "OFFBOARD", True, 0, "flying")
    assert len(gate.check(fast) or "") < 100
    assert num(1.2345) == "1.23" and num(1766000000.1234, 3) == "1766000000.123"
    assert num(float("inf")) == "inf" and num(-1e300) == "-1e+300"


def test_a_shared_sessions_counts_are_told_as_the_processes_not_as_one_vehicles(caplog):
    """Daemons of one process (companion.pack) share a session: its counts belong to no one
    vehicle, so their lines carry none, while the daemon's own counts carry its vehicle."""
    import json
    from pathlib import Path

    from companion.config import load_config
    from companion.daemon import Daemon
    from companion.logs import VEHICLE, _JsonFormatter

    class SharedBus:
        def __init__(self) -> None:
            self.bad = RateLimited(logging.getLogger("companion.bus"), "bad_payload_ignored")

        def counters(self) -> list[RateLimited]:
            return [self.bad]

    formatted: list[dict] = []

    class Lines(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:  # formatted where it is logged
            formatted.append(json.loads(_JsonFormatter().format(record)))

    handler = Lines(logging.WARNING)
    logging.getLogger().addHandler(handler)
    d = Daemon(load_config(Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml", 1))
    d.bus = SharedBus()  # type: ignore[assignment]
    token = VEHICLE.set(1)
    try:
        for _ in range(2):  # the first hits are told at once, the second ones are due
            d.bus.bad.hit(4)
            d.infeasible.hit(1)
        formatted.clear()
        d._tell_counts(RateLimited.flush)
    finally:
        VEHICLE.reset(token)
        logging.getLogger().removeHandler(handler)
    lines = {line["event"]: line for line in formatted}
    assert lines["bad_payload_ignored"]["count"] == 8 and "vehicle" not in lines["bad_payload_ignored"]
    assert lines["infeasible"]["count"] == 2 and lines["infeasible"]["vehicle"] == 1
