"""Own telemetry stays fresh over a real MAVSDK link when the vehicle's boot clock runs off the
wall clock's rate (the emulator's ``clock_rate`` fault, as PX4 SITL's lockstep time does)."""

from __future__ import annotations

import asyncio
import time

import pytest

from companion.link import VehicleLink
from sim.testkit import EmulatedFleet

pytestmark = pytest.mark.timeout(90)


@pytest.mark.parametrize("rate", [0.9, 1.1])
def test_measurement_times_stay_true_when_the_vehicle_clock_runs_off_rate(rate: float) -> None:
    async def fly() -> list[float]:
        with EmulatedFleet(count=1) as fleet:
            fleet[0].clock_rate(rate)
            link = await VehicleLink.connect(fleet[0].mavsdk_url, timeout_s=20.0)
            try:
                ages: list[float] = []
                for _ in range(40):  # 20 s: the offset-only clock passed 0.5 s after 5 s at 0.9
                    await asyncio.sleep(0.5)
                    assert link.own is not None
                    ages.append(time.time() - link.own.t_s)
                return ages
            finally:
                await link.close()

    ages = asyncio.run(fly())
    # LOCAL_POSITION_NED comes at 30 Hz: the newest is at most ~35 ms old plus loop latency.
    assert max(ages[4:]) < 0.15, ages
    assert min(ages) > -0.01, ages  # never stamped after it arrived
