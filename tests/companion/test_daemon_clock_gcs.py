"""The daemon's clock and ground-station hooks, tick by tick, against a fake link and bus:
states carry the clock offset; the GPS time base stamps and judges on GPS time; a threat is
sent through the reporter's sender; a failing sender never stops the tick."""

from __future__ import annotations

import time

import numpy as np
from msgspec.structs import replace

from companion.gcsreport import GcsReport, GcsSettings
from companion.link import OwnState
from companion.schema import SCHEMA_VERSION, ObstacleTrack, VehicleState
from companion.vehicleclock import ClockSettings, ClockWatch
from tests.companion.test_safety import daemon, fresh


def watch(offset_s: float, settings: ClockSettings) -> ClockWatch:
    w = ClockWatch(settings, 1)
    t = time.time()
    for k in range(3):
        w.clock.on_system_time(int((t - 3 + k - offset_s) * 1e6), t - 3 + k)
    return w


class Sender:
    def __init__(self, fail: bool = False) -> None:
        self.sent: list[tuple[str, dict]] = []
        self.fail = fail

    def send(self, name: str, fields: dict) -> None:
        if self.fail:
            raise OSError("no route to PX4")
        self.sent.append((name, fields))

    def close(self) -> None:
        pass


def states(bus) -> list[VehicleState]:
    return [p for _, p in bus.put_log if isinstance(p, VehicleState)]


async def test_states_carry_the_measured_offset_on_the_host_time_base() -> None:
    d, link, bus = daemon()
    await d._tick()
    fresh(link)
    await d._tick()
    assert not states(bus)[-1].clock_known  # not measured: said so, not 0 ms
    d.clock = watch(0.03, d.cfg.clock)
    d._poll_clock = lambda: None  # no MAVSDK behind the fake link
    fresh(link)
    await d._tick()
    s = states(bus)[-1]
    assert s.clock_known and abs(s.clock_offset_s - 0.03) < 1e-5 and s.time_base == "host"
    assert d.time_offset_s == 0.0 and abs(s.t_meas_s - link.own.t_s) < 1e-9


async def test_the_gps_time_base_stamps_states_and_judges_ages_on_gps_time() -> None:
    d, link, bus = daemon()
    d.cfg = replace(d.cfg, clock=ClockSettings(time_base="gps"))
    d.clock = watch(0.2, ClockSettings(max_offset_s=0.5, time_base="gps"))
    d.clock.poll = lambda send: None
    d._poll_clock()
    assert abs(d.time_offset_s - 0.2) < 1e-5
    fresh(link)
    await d._tick()
    s = states(bus)[-1]
    assert s.time_base == "gps" and abs(s.t_meas_s - (link.own.t_s - 0.2)) < 1e-5
    assert not d.telemetry_lost  # own telemetry judged on the same base: fresh
    # A member's state stamped on GPS time now is fresh, not 200 ms old.
    assert abs(d._now() - (time.time() - 0.2)) < 0.01


async def test_a_threat_reaches_the_sender_and_a_failing_sender_never_stops_the_tick() -> None:
    for fail in (False, True):
        d, link, bus = daemon()
        sender = Sender(fail)
        d.gcs = GcsReport(GcsSettings(), sender)
        now = time.time()
        d.view.add_obstacle(ObstacleTrack(SCHEMA_VERSION, "adsb-abc123", now, (40.0, 0.0, -10.0),
                                          (-10.0, 0.0, 0.0), 5.0, "adsb"), now)
        link.own = OwnState(now, np.array([0.0, 0.0, -10.0]), np.zeros(3))
        await d._tick()
        assert states(bus), "the tick went on"
        if fail:
            assert d.gcs.failed == 2 and not sender.sent
        else:
            names = [n for n, _ in sender.sent]
            assert names == ["COLLISION", "STATUSTEXT"]
            collision = sender.sent[0][1]
            assert (collision["src"], collision["id"]) == (0, 0xABC123)
            assert "adsb adsb-abc123" in sender.sent[1][1]["text"]
