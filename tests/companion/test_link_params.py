"""The link reads PX4's speed limit from the emulator over MAVSDK's param plugin, and the
daemon's advice when it is below ``v_max`` (trajectory setpoints are capped there)."""

from __future__ import annotations

import pytest

from companion.daemon import speed_limit_advice
from companion.link import VehicleLink
from sim.emulator import Fleet, PortBases
from sim.ports import free_udp_block

pytestmark = pytest.mark.timeout(60)


async def test_the_link_reads_px4s_horizontal_speed_limit() -> None:
    ports = PortBases(api_bind=free_udp_block(1), api_remote=free_udp_block(1), gcs_bind=None)
    async with Fleet(1, ports, params={"MPC_XY_VEL_MAX": 7.5}):
        link = await VehicleLink.connect(f"udpin://0.0.0.0:{ports.api_remote}", 10.0)
        try:
            assert await link.horizontal_speed_limit() == pytest.approx(7.5)
        finally:
            await link.close()


def test_a_speed_limit_below_v_max_is_told_with_what_to_set() -> None:
    why = speed_limit_advice(12.0, 20.0)
    assert why is not None and "MPC_XY_VEL_MAX >= 20" in why and "12 m/s" in why
    assert speed_limit_advice(12.0, 12.0) is None and speed_limit_advice(None, 20.0) is None
