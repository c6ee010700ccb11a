"""The onboard link's message rates, and time_boot_ms against the wall clock.

Rates are PX4's `-m onboard` defaults (mavlink_main.cpp), counted over RATE_WINDOW_S by a
pymavlink client. The tolerance is from the spread measured on PX4 SITL here (lockstep, a
few percent slow, on a shared 2-core machine) and the emulator."""

from __future__ import annotations

import time

import pytest

from .backends import Vehicle
from .gcs import Gcs

pytestmark = pytest.mark.timeout(90)

RATE_WINDOW_S = 6.0
# (message, PX4's onboard rate in Hz, relative tolerance)
RATES = [("ATTITUDE", 100.0, 0.2), ("ATTITUDE_QUATERNION", 50.0, 0.2), ("GLOBAL_POSITION_INT", 50.0, 0.2),
         ("LOCAL_POSITION_NED", 30.0, 0.2), ("ODOMETRY", 30.0, 0.2), ("ALTITUDE", 10.0, 0.25),
         ("SYS_STATUS", 5.0, 0.3), ("EXTENDED_SYS_STATE", 5.0, 0.3), ("HEARTBEAT", 1.0, 0.35),
         ("SYSTEM_TIME", 1.0, 0.35), ("TIMESYNC", 10.0, 0.25)]


@pytest.fixture(scope="module")
def counts(vehicle: Vehicle) -> tuple[dict[str, int], float, list[tuple[float, int]]]:
    """One window of the link: counts per message, the window length, and (receipt wall time,
    time_boot_ms) of every LOCAL_POSITION_NED."""
    g = Gcs(vehicle.pymavlink_url, vehicle.sysid)
    try:
        g.wait_heartbeat()
        g.recv("LOCAL_POSITION_NED", 2.0)
        seen: dict[str, int] = {}
        stamps: list[tuple[float, int]] = []
        t0 = time.monotonic()
        while (now := time.monotonic()) - t0 < RATE_WINDOW_S:
            m = g.conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != vehicle.sysid or m.get_srcComponent() != 1:
                continue
            t = m.get_type()
            seen[t] = seen.get(t, 0) + 1
            if t == "LOCAL_POSITION_NED":
                stamps.append((now, m.time_boot_ms))
        return seen, time.monotonic() - t0, stamps
    finally:
        g.close()


@pytest.mark.parametrize("name, rate_hz, tol", RATES, ids=[r[0] for r in RATES])
def test_onboard_link_rate(counts: tuple[dict[str, int], float, list], name: str, rate_hz: float,
                           tol: float) -> None:
    seen, window_s, _ = counts
    measured = seen.get(name, 0) / window_s
    print(f"{name}: {measured:.1f} Hz (PX4 default {rate_hz:g})")
    assert abs(measured - rate_hz) <= tol * rate_hz, f"{name} at {measured:.1f} Hz, expected {rate_hz:g} Hz"


def test_time_boot_ms_runs_with_the_wall_clock(counts: tuple[dict[str, int], float, list],
                                               record_property: object) -> None:
    """Monotonic, and at 0.85-1.15 of the wall clock's rate: PX4 SITL's lockstep clock ran
    ~3 % slow here, the emulator's is the wall clock. The least-squares slope is reported."""
    _, _, stamps = counts
    assert len(stamps) > 50
    boots = [b for _, b in stamps]
    assert all(b2 >= b1 for b1, b2 in zip(boots, boots[1:])), "time_boot_ms went backwards"
    n = len(stamps)
    mx = sum(t for t, _ in stamps) / n
    my = sum(b for _, b in stamps) / n / 1000.0
    sxx = sum((t - mx) ** 2 for t, _ in stamps)
    sxy = sum((t - mx) * (b / 1000.0 - my) for t, b in stamps)
    rate = sxy / sxx
    print(f"time_boot_ms rate {rate:.4f} of the wall clock over {stamps[-1][0] - stamps[0][0]:.1f} s")
    record_property("time_boot_rate", round(rate, 4))  # type: ignore[operator]
    assert 0.85 <= rate <= 1.15


def test_system_time_is_the_realtime_clock_and_timesync_is_answered_with_the_boot_time(
        gcs: Gcs) -> None:
    """What the companion's clock check reads (companion.vehicleclock): SYSTEM_TIME's
    time_unix_usec is PX4's realtime clock, the host's in SITL (1-7 ms from receipt measured
    on PX4 SITL here; 50 ms allows a loaded machine), and a TIMESYNC request (tc1 0) is
    answered with tc1 = the boot time in ns and ts1 echoed."""
    st = gcs.recv("SYSTEM_TIME", 3.0)
    receipt_s = time.time()
    assert st is not None, "no SYSTEM_TIME within 3 s"
    assert abs(receipt_s - st.time_unix_usec / 1e6) < 0.05, receipt_s - st.time_unix_usec / 1e6
    lp = gcs.recv("LOCAL_POSITION_NED", 1.0)
    gcs.send(gcs.mav.timesync_send, 0, 987654321)
    reply = gcs.recv("TIMESYNC", 2.0, cond=lambda m: m.tc1 != 0 and m.ts1 == 987654321)
    assert reply is not None, "TIMESYNC request not answered"
    assert abs(reply.tc1 / 1e6 - lp.time_boot_ms) < 250, (reply.tc1, lp.time_boot_ms)
