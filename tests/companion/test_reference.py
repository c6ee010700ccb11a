"""The reference law (companion/reference.py): what the daemon and the offline airframes fly."""

from __future__ import annotations

import numpy as np
import pytest

from companion.reference import ReferenceLaw, TrackingError

LAW = ReferenceLaw(period_s=0.05, v_max_mps=5.0, reset_m=3.0, reset_mps=2.5)


def test_first_reference_leads_the_measured_state_by_the_lag() -> None:
    pos, vel, off = LAW.planned_state(None, np.zeros(3), np.array([2.0, 0.0, 0.0]), 0.4)
    assert np.allclose(pos, [0.8, 0.0, 0.0]) and np.allclose(vel, [2.0, 0.0, 0.0]) and off is None


def test_a_reference_within_the_bounds_is_kept_and_one_beyond_is_pulled_onto_them() -> None:
    ref = (np.array([1.0, 0.5, 0.0]), np.array([2.0, 0.0, 0.0]))
    pos, vel, off = LAW.planned_state(ref, np.zeros(3), np.array([2.0, 0.0, 0.0]), 0.4)
    assert pos is ref[0] and vel is ref[1] and off is None
    far = (np.array([0.8, 6.0, 0.0]), np.array([2.0, 5.0, 0.0]))
    pos, vel, off = LAW.planned_state(far, np.zeros(3), np.array([2.0, 0.0, 0.0]), 0.4)
    assert off == pytest.approx((6.0, 5.0))
    assert np.allclose(pos, [0.8, 3.0, 0.0]) and np.allclose(vel, [2.0, 2.5, 0.0])


def test_advance_and_setpoint_integrate_the_acceleration_within_v_max() -> None:
    p, v, a = np.zeros(3), np.array([4.99, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])
    nxt = LAW.advance(p, v, a)
    assert nxt[0] == pytest.approx([4.99 * 0.05 + 0.5 * 3.0 * 0.05 ** 2, 0.0, 0.0])
    assert np.linalg.norm(nxt[1]) == pytest.approx(5.0)
    sp_pos, sp_vel, sp_acc = LAW.setpoint(p, v, a)
    assert sp_pos[0] == pytest.approx(4.99 * 0.025 + 0.5 * 3.0 * 0.025 ** 2)
    assert np.linalg.norm(sp_vel) == pytest.approx(5.0) and np.allclose(sp_acc, a)


def test_tracking_error_is_the_miss_of_the_reference_decided_a_lag_ago() -> None:
    err = TrackingError(period_s=0.1, window_s=1.0)
    # The reference at t=0 says the vehicle is at (1, 0, 0) at t=0.3, moving 1 m/s north.
    err.observe(0.0, np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), 0.3)
    for k in (1, 2):
        err.observe(0.1 * k, np.zeros(3), np.zeros(3), np.zeros(3), 10.0)
    assert err.error_m == 0.0
    # At t=0.4 it is due (0.1 s past, 1.1 m north); the vehicle is at 0.6 m: 0.5 m missed.
    err.observe(0.4, np.array([0.6, 0.0, 0.0]), np.zeros(3), np.zeros(3), 10.0)
    assert err.error_m == pytest.approx(0.5)
    for k in range(5, 16):  # a window later (and nothing due), forgotten
        err.observe(0.1 * k, np.zeros(3), np.zeros(3), np.zeros(3), 10.0)
    assert err.error_m == 0.0
