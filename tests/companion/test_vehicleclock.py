"""The host clock against the vehicle's GPS time (companion.vehicleclock): estimate, bound,
refusal, and bad input (GPS time jumping back an hour)."""

from __future__ import annotations

import json
import math

import msgspec
import pytest

from companion.fleetview import FUTURE_TOLERANCE_S
from companion.vehicleclock import (
    DEFAULT_MAX_OFFSET_S,
    RESTART_AFTER,
    ClockSettings,
    ClockWatch,
    GpsClock,
    clock_refusal,
)

T0 = 1_797_600_000.0


def feed(clock: GpsClock, offset_s: float, delays_s: list[float], start_s: float = T0) -> float:
    """SYSTEM_TIME once a second from a vehicle whose GPS time is ``host - offset_s``."""
    t = start_s
    for d in delays_s:
        clock.on_system_time(int((t - offset_s) * 1e6), t + d)
        t += 1.0
    return t


@pytest.mark.parametrize("offset_s", [-0.2, -0.03, 0.0, 0.03, 0.2])
def test_the_offset_is_the_fastest_sample_less_half_the_fastest_round_trip(offset_s: float) -> None:
    clock = GpsClock()
    assert clock.offset_s is None
    feed(clock, offset_s, [0.004, 0.012, 0.003, 0.020, 0.006])
    for rtt in (0.009, 0.004, 0.015):
        clock.on_timesync_rtt(rtt)
    assert clock.offset_s == pytest.approx(offset_s + 0.003 - 0.002, abs=1e-6)


def test_no_estimate_before_three_samples_and_no_time_is_no_sample() -> None:
    clock = GpsClock()
    feed(clock, 0.0, [0.001, 0.001])
    assert clock.offset_s is None
    clock.on_system_time(0, T0 + 5)  # PX4 without a time yet
    clock.on_system_time(946684800 * 1_000_000, T0 + 6)  # 2000-01-01: PX4's default, not a time
    assert clock.offset_s is None
    feed(clock, 0.0, [0.001], T0 + 7)
    assert clock.offset_s == pytest.approx(0.001, abs=1e-6)


def test_gps_time_jumping_back_an_hour_is_refused_and_the_estimate_keeps_its_value() -> None:
    clock = GpsClock()
    t = feed(clock, 0.01, [0.002] * 5)
    whys = [clock.on_system_time(int((t + k - 0.01 - 3600.0) * 1e6), t + k + 0.002)
            for k in range(RESTART_AFTER - 1)]
    assert all(w is not None and "-3600.000 s" in w for w in whys), whys
    assert clock.refused == RESTART_AFTER - 1
    assert clock.offset_s == pytest.approx(0.012, abs=1e-6) and clock.base_offset_s == pytest.approx(0.012, abs=1e-6)
    # A sample back on the old time clears the suspicion: one jump never restarts anything.
    clock.on_system_time(int((t + 10 - 0.01) * 1e6), t + 10.002)
    assert clock.restarts == 0 and clock.offset_s == pytest.approx(0.012, abs=1e-6)


def test_a_lasting_new_time_restarts_the_estimate_but_not_the_gps_time_base() -> None:
    clock = GpsClock(bound_s=0.05)
    t = feed(clock, 0.01, [0.002] * 5)
    for k in range(RESTART_AFTER):
        clock.on_system_time(int((t + k - 0.01 - 3600.0) * 1e6), t + k + 0.002)
    assert clock.restarts == 1
    assert clock.offset_s == pytest.approx(3600.012, abs=1e-6)
    assert clock.base_offset_s == pytest.approx(0.012, abs=1e-6)  # never follows a step out of the bound


def test_the_bound_is_the_skew_the_consensus_tolerates_and_its_refusal_says_what_to_do() -> None:
    assert DEFAULT_MAX_OFFSET_S == FUTURE_TOLERANCE_S == 0.05
    settings = ClockSettings()
    assert clock_refusal(0.03, settings) is None and clock_refusal(-0.03, settings) is None
    for offset in (0.2, -0.2):
        why = clock_refusal(offset, settings)
        assert why is not None and f"{offset * 1e3:+.0f} ms" in why and "50 ms" in why
        assert "chrony" in why
    assert "no GPS time" in clock_refusal(None, settings)
    assert clock_refusal(None, ClockSettings(max_offset_s=0.0)) is None
    assert clock_refusal(5.0, ClockSettings(max_offset_s=0.0)) is None


def test_settings_out_of_range_are_refused() -> None:
    with pytest.raises(msgspec.ValidationError, match="max_offset_s"):
        msgspec.convert({"max_offset_s": -1.0}, ClockSettings)
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({"time_base": "utc"}, ClockSettings)


def test_the_watch_times_its_own_timesync_requests_and_ignores_other_replies() -> None:
    watch = ClockWatch(ClockSettings(), vehicle_sysid=3)
    sent: list[tuple[str, dict]] = []
    watch.poll(lambda name, fields: sent.append((name, fields)))
    assert sent and sent[0][0] == "TIMESYNC" and sent[0][1]["tc1"] == 0
    ts1 = sent[0][1]["ts1"]
    watch._on_timesync(json.dumps({"tc1": 5, "ts1": ts1 + 1}), 3)  # MAVSDK's, not ours
    watch._on_timesync(json.dumps({"tc1": 0, "ts1": 7}), 3)  # PX4's own request
    watch._on_timesync(json.dumps({"tc1": 5, "ts1": ts1}), 9)  # another system
    assert not watch.clock._rtts
    watch._on_timesync(json.dumps({"tc1": 5, "ts1": ts1}), 3)
    assert len(watch.clock._rtts) == 1 and 0.0 <= watch.clock.link_delay_s < 1.0
    watch._guarded(watch._on_system_time, "not json", 3)  # counted, never raised
    assert watch.jumps.count == 1
    assert math.isfinite(watch.clock.link_delay_s)


def test_a_jump_through_the_watch_is_a_counted_log_line_never_an_exception(caplog) -> None:
    import logging
    import time as _time

    caplog.set_level(logging.WARNING, logger="companion.clock")
    watch = ClockWatch(ClockSettings(), vehicle_sysid=1)
    now = _time.time()
    for k in range(3):
        watch.clock.on_system_time(int((now - 3 + k) * 1e6), now - 3 + k + 0.001)
    watch._on_system_time(json.dumps({"time_unix_usec": int((now - 3600.0) * 1e6),
                                      "time_boot_ms": 1}), 1)
    assert watch.jumps.count == 1 and watch.clock.refused == 1
    lines = [r for r in caplog.records if r.getMessage() == "gps_time_refused"]
    assert lines and "GPS time jumped by -3599.99" in lines[0].fields["why"]
    assert abs(watch.clock.offset_s) < 0.01
