"""Own telemetry is stamped with its measurement time (PX4's time_boot_ms on the fleet clock),
so a frozen-then-resumed companion never takes its queued backlog for fresh data."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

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


def test_boot_clock_keeps_the_fastest_delay_and_starts_over_on_reboot() -> None:
    clock = BootClock()
    assert clock.to_wall(10.0, 1000.002) == 1000.002
    assert clock.to_wall(10.1, 1000.101) == 1000.101  # faster sample: the line lowered
    # A 3.3 s late one does not pull the line: stamped at its measurement time.
    assert abs(clock.to_wall(10.2, 1003.5) - 1000.201) < 1e-9
    assert clock.to_wall(0.5, 2000.0) == 2000.0  # boot time went back: PX4 rebooted, start over


def _fly_clock(rate: float, duration_s: float, seed: int = 1,
               freeze: tuple[float, float] | None = None,
               rate_after: tuple[float, float] | None = None) -> np.ndarray:
    """30 Hz samples of a vehicle clock running at ``rate`` x the wall clock, with loopback-like
    delays (1 ms + exponential 3 ms, 2 % of them 200 ms late) and, optionally, the companion
    frozen from ``freeze[0]`` for ``freeze[1]`` s (the backlog then arrives in a burst), and
    the rate changed to ``rate_after[1]`` at ``rate_after[0]`` s.
    Rows: wall time since start, error of the mapped measurement time (s)."""
    rng = np.random.default_rng(seed)
    clock, rows, wall0, boot_s = BootClock(), [], 1000.0, 7.0
    for k in range(int(duration_s * 30)):
        wall_s = k / 30
        boot_s += (rate if rate_after is None or wall_s < rate_after[0] else rate_after[1]) / 30
        delay_s = 0.001 + rng.exponential(0.003) + (0.2 if rng.random() < 0.02 else 0.0)
        receipt_s = wall_s + delay_s
        if freeze is not None and freeze[0] <= receipt_s < freeze[0] + freeze[1]:
            receipt_s = freeze[0] + freeze[1] + 1e-4 * (k % 100)
        mapped_s = clock.to_wall(boot_s, wall0 + receipt_s)
        rows.append((wall_s, mapped_s - (wall0 + wall_s)))
    return np.array(rows)


@pytest.mark.parametrize("rate", [0.9, 0.97, 1.0, 1.0 + 50e-6, 1.1])
def test_the_clock_rate_is_estimated_so_measurement_times_stay_true(rate: float) -> None:
    """PX4 SITL's lockstep time ran 0.97-0.99 x the wall clock here; a board drifts by ppm. With
    the offset alone the stamps fell 30 ms behind per second and passed the telemetry timeout
    (0.5 s) after ~17 s: the vehicle looked lost at offboard start."""
    err = _fly_clock(rate, 60.0)
    assert np.abs(err[:, 1]).max() < 0.25  # from the first sample on: under the timeout
    assert np.abs(err[err[:, 0] > 5.0, 1]).max() < 0.015


@pytest.mark.parametrize("before, after", [(1.0, 0.9), (0.9, 1.0), (0.97, 1.1)])
def test_a_rate_that_changes_with_the_load_is_followed(before: float, after: float) -> None:
    """Lockstep SITL slows when other processes take the CPU, and speeds up when they stop."""
    err = _fly_clock(before, 60.0, rate_after=(25.0, after))
    # A step of 10 % is followed within ~2 s (the lookback), lagging 0.18 s at worst: under the
    # telemetry timeout (0.5 s).
    assert np.abs(err[err[:, 0] > 5.0, 1]).max() < 0.25
    assert np.abs(err[err[:, 0] > 32.0, 1]).max() < 0.015


def test_a_backlog_does_not_tilt_the_estimated_rate() -> None:
    err = _fly_clock(0.97, 40.0, freeze=(20.0, 3.0))
    assert np.abs(err[err[:, 0] > 5.0, 1]).max() < 0.015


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
