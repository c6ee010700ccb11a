"""PX4's geofence plan as the companion takes it (docs/geofence.md): a ground station uploads an
inclusion polygon and an exclusion circle with MAVSDK's ``mission_raw`` to the emulator (which
stores fence items as PX4's dataman does), and :func:`companion.geofence.download_px4_fence`
downloads them over the same protocol as a fence in the fleet frame."""

from __future__ import annotations

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.plugins.mission_raw import MissionItem
from pymavlink.dialects.v20 import common as m

from companion.geofence import download_px4_fence
from sim.emulator import Fleet
from sim.emulator.geo import LocalProjection

from .conftest import connect, free_ports

pytestmark = pytest.mark.timeout(25)

SQUARE = [(-20.0, -20.0), (-20.0, 80.0), (60.0, 80.0), (60.0, -20.0)]


async def test_a_geofence_uploaded_to_px4_is_downloaded_as_the_fleet_frames_fence() -> None:
    ports = free_ports(1)
    async with Fleet(1, ports) as fleet:
        v = fleet.vehicles[0]
        origin = (v.origin.lat_deg, v.origin.lon_deg, v.origin.alt_m)
        proj = LocalProjection(v.origin)

        def item(seq: int, command: int, n: float, e: float, p1: float) -> MissionItem:
            lat, lon = proj.to_global(n, e)
            return MissionItem(seq, m.MAV_FRAME_GLOBAL_INT, command, 0, 1, p1, 0.0, 0.0, 0.0,
                               round(lat * 1e7), round(lon * 1e7), 0.0, m.MAV_MISSION_TYPE_FENCE)

        items = [item(k, m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, n, e, 4.0)
                 for k, (n, e) in enumerate(SQUARE)]
        items.append(item(4, m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 20.0, 30.0, 8.0))
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            drone = await connect(sdk, ports.api_remote)
            await MissionRawAsync(drone.system).upload_geofence(items)
            fence = await download_px4_fence(drone.system, origin, 1.5)
    assert fence is not None and fence.margin_m == 1.5
    assert len(fence.inclusion) == 1 and not fence.exclusion and not fence.inclusion_circles
    # PX4's azimuthal projection against the fleet frame's equirectangular one, and 1e-7 deg
    # rounding: a few centimetres over 100 m
    assert [x for vertex in fence.inclusion[0] for x in vertex] == pytest.approx(
        [x for vertex in SQUARE for x in vertex], abs=0.05)
    (circle,) = fence.exclusion_circles
    assert circle.centre_ne_m == pytest.approx((20.0, 30.0), abs=0.05)
    assert circle.radius_m == pytest.approx(8.0)
