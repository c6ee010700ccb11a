"""Parameters over MAVLink (pymavlink) and MAVSDK's param plugin: read, set, and what a
non-finite or out-of-range write does.

PX4 SITL (v1.17) stores and echoes whatever PARAM_SET of the right type carries: NaN, -5 and
1e6 for MIS_TAKEOFF_ALT, 99 for the enum COM_OBL_RC_ACT all come back in PARAM_VALUE and on a
later read (it then fails to save the NaN: "invalid BSON value nan", and a takeoff with it
wedged PX4 SITL, no more MAVLink; so these tests put the value back at once and never fly
with it). The emulator answers the same, and keeps flying with the last usable value."""

from __future__ import annotations

import math
import struct

import pytest
from mavsdk.asyncio import Mavsdk

from sim.step_response import Drone

from .backends import Vehicle, mavsdk_configuration
from .gcs import Gcs, M

pytestmark = pytest.mark.timeout(90)


def _int(pv: object) -> int:
    return struct.unpack("<i", struct.pack("<f", pv.param_value))[0]  # type: ignore[attr-defined]


def _wire(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def test_read_by_name_with_type_index_and_count(vehicle: Vehicle, gcs: Gcs) -> None:
    pv = gcs.param("MIS_TAKEOFF_ALT")
    assert pv is not None
    assert pv.param_type == M.MAV_PARAM_TYPE_REAL32 and pv.param_value == pytest.approx(2.5)
    assert 0 <= pv.param_index < pv.param_count
    pv = gcs.param("COM_OBL_RC_ACT")
    assert pv is not None and pv.param_type == M.MAV_PARAM_TYPE_INT32 and _int(pv) == 0
    for name, default in (("COM_OF_LOSS_T", 1.0), ("MPC_XY_VEL_MAX", 12.0), ("MPC_ACC_HOR", 3.0),
                          ("MPC_XY_VEL_P_ACC", 1.8), ("SIH_MASS", 1.0),
                          # The emulator's default airframe drags less than PX4's SIH quadcopter
                          # (sim/emulator/dynamics.py, TILT_LAG_S): listed in its README.
                          ("SIH_KDV", 0.1 if vehicle.backend == "emulator" else 1.0)):
        pv = gcs.param(name)
        assert pv is not None and pv.param_value == pytest.approx(default), name


def test_set_is_echoed_and_read_back(gcs: Gcs) -> None:
    pv = gcs.param_set("MIS_TAKEOFF_ALT", 4.0)
    assert pv is not None and pv.param_value == pytest.approx(4.0)
    assert gcs.param("MIS_TAKEOFF_ALT").param_value == pytest.approx(4.0)
    assert gcs.param_set("MIS_TAKEOFF_ALT", 2.5).param_value == pytest.approx(2.5)


@pytest.mark.parametrize("value", [math.nan, math.inf, -5.0, 1e6])
def test_non_finite_and_out_of_range_values_are_stored_and_echoed(gcs: Gcs, value: float) -> None:
    try:
        pv = gcs.param_set("MIS_TAKEOFF_ALT", value)
        assert pv is not None
        back = gcs.param("MIS_TAKEOFF_ALT")
        for got in (pv.param_value, back.param_value):
            assert math.isnan(got) if math.isnan(value) else got == pytest.approx(value)
    finally:
        assert gcs.param_set("MIS_TAKEOFF_ALT", 2.5).param_value == pytest.approx(2.5)


def test_out_of_range_enum_is_stored_and_echoed(gcs: Gcs) -> None:
    try:
        pv = gcs.param_set("COM_OBL_RC_ACT", _wire(99), M.MAV_PARAM_TYPE_INT32)
        assert pv is not None and _int(pv) == 99 and _int(gcs.param("COM_OBL_RC_ACT")) == 99
    finally:
        assert _int(gcs.param_set("COM_OBL_RC_ACT", _wire(0), M.MAV_PARAM_TYPE_INT32)) == 0


def test_wrong_type_is_ignored_without_an_answer(gcs: Gcs) -> None:
    """mavlink_parameters.cpp: "param types mismatch", nothing set, nothing sent in answer. A
    PARAM_VALUE of the name may still come, carrying the value it has (PX4's change broadcast of
    an earlier test's write, late on a loaded machine), never the one written."""
    answer = gcs.param_set("COM_OBL_RC_ACT", 3.0, M.MAV_PARAM_TYPE_REAL32, timeout_s=1.5)
    assert answer is None or _int(answer) == 0, (answer, _int(answer))
    assert _int(gcs.param("COM_OBL_RC_ACT")) == 0


async def test_mavsdk_param_plugin_reads_and_sets(vehicle: Vehicle) -> None:
    async with Mavsdk(mavsdk_configuration()) as sdk:
        await sdk.add_any_connection(vehicle.mavsdk_url)
        system = await sdk.first_autopilot(timeout_s=20.0)
        assert system is not None
        drone = Drone(system)
        assert await drone.param.get_param_float("MPC_XY_VEL_MAX") == pytest.approx(12.0)
        assert await drone.param.get_param_int("COM_OBL_RC_ACT") == 0
        await drone.param.set_param_float("MPC_XY_VEL_MAX", 10.0)
        assert await drone.param.get_param_float("MPC_XY_VEL_MAX") == pytest.approx(10.0)
        await drone.param.set_param_float("MPC_XY_VEL_MAX", 12.0)
        assert await drone.param.get_param_float("MPC_XY_VEL_MAX") == pytest.approx(12.0)
