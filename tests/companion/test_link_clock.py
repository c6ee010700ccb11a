"""Own telemetry is stamped with its measurement time (PX4's time_boot_ms on the fleet clock),
so a frozen-then-resumed companion never takes its queued backlog for fresh data."""

from __future__ import annotations

import json
import logging

import numpy as np

from companion.link import BootClock, VehicleLink
from companion.logs import RateLimited


def _link() -> VehicleLink:
    link = VehicleLink.__new__(VehicleLink)  # the sample handling only; no MAVSDK behind it
    link.own, link.clock = None, BootClock()
    link.dropped = RateLimited(logging.getLogger("test"), "telemetry_sample_dropped")
    return link


def _sample(boot_ms: int, north: float) -> str:
    return json.dumps({"time_boot_ms": boot_ms, "x": north, "y": 0.0, "z": -10.0,
                       "vx": 8.0, "vy": 0.0, "vz": 0.0})


def test_boot_clock_keeps_the_fastest_delay_and_follows_drift_slowly() -> None:
    clock = BootClock(drift_per_s=1e-4)
    assert clock.to_wall(10.0, 1000.002) == 1000.002
    assert clock.to_wall(10.1, 1000.101) == 1000.101  # faster sample: offset lowered
    # A 3.3 s late one is not trusted: the offset only rises by the drift allowance (1e-4 * 0.1 s).
    assert abs(clock.to_wall(10.2, 1003.5) - (1000.201 + 1e-5)) < 1e-9
    assert clock.to_wall(0.5, 2000.0) == 2000.0  # boot time went back: PX4 rebooted, start over


def test_a_backlog_after_a_freeze_is_stamped_old_and_never_replaces_newer_data() -> None:
    link = _link()
    wall0 = 5000.0
    for k in range(30):  # 1 s of 30 Hz telemetry, each received 2 ms after measurement
        link.on_local_position(_sample(1000 + 33 * k, 8.0 * 0.033 * k), wall0 + 0.033 * k + 0.002)
    before = link.own
    # Frozen for 3 s: on resume the 3 s backlog arrives in a burst, all received "now".
    resume_s = wall0 + 0.033 * 29 + 3.0
    for k in range(30, 120):
        link.on_local_position(_sample(1000 + 33 * k, 8.0 * 0.033 * k), resume_s + 1e-4 * (k - 30))
    assert link.own.t_s > before.t_s
    # The newest sample is stamped with its measurement time (~3 s before receipt), not "now",
    # to within the drift allowance (1e-4 per second of vehicle time: 0.4 ms over 3.9 s).
    assert abs(link.own.t_s - (wall0 + 0.033 * 119 + 0.002)) < 5e-4
    assert resume_s - link.own.t_s > 0.0
    # A sample older than the newest already used (by less than 1 s; more would be a PX4
    # reboot, which restarts the clock) is dropped and counted.
    newest = link.own
    link.on_local_position(_sample(1000 + 33 * 110, 0.0), resume_s + 0.1)
    assert link.own is newest and link.dropped.count == 1


def test_non_finite_or_broken_samples_are_dropped_and_counted() -> None:
    link = _link()
    link.on_local_position(_sample(1000, 0.0).replace("0.0", "NaN", 1), 1.0)
    link.on_local_position("{not json", 1.0)
    link.on_local_position(json.dumps({"time_boot_ms": 5}), 1.0)
    assert link.own is None and link.dropped.count == 3
    link.on_local_position(_sample(1000, 1.0), 2.0)
    np.testing.assert_allclose(link.own.position_ned_m, (1.0, 0.0, -10.0))
