"""The emulator refuses what PX4 refuses, and answers every command (pymavlink client)."""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as m

from sim.emulator import Fleet

from .conftest import Client

pytestmark = pytest.mark.timeout(30)
NAN, INF = math.nan, math.inf


def _int_wire(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


async def _param_list(client: Client) -> dict[str, object]:
    client.mav.param_request_list_send(1, 1)
    values: dict[str, object] = {}
    while (pv := await client.arecv("PARAM_VALUE", 0.5)) is not None:
        values[pv.param_id] = pv
    return values


async def test_bad_param_values_are_stored_and_echoed_as_px4_does_but_not_used(client: Client,
                                                                             fleet1: Fleet) -> None:
    """PX4 stores and echoes any value of the right type (measured on PX4 SITL: NaN, -5, 1e6);
    the emulator reports it the same way but flies on with the last usable value."""
    v = fleet1.vehicles[0]
    for bad in (NAN, INF, -INF, 1e38, -1.0, 81.0):
        client.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", bad, m.MAV_PARAM_TYPE_REAL32)
        echo = await client.arecv("PARAM_VALUE", cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT")
        assert echo is not None, bad
        assert (math.isnan(echo.param_value) if math.isnan(bad) else echo.param_value == pytest.approx(bad)), bad
    for bad in (99, -1, 8):  # COM_OBL_RC_ACT is an enum 0..7
        client.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", _int_wire(bad), m.MAV_PARAM_TYPE_INT32)
        echo = await client.arecv("PARAM_VALUE", cond=lambda p: p.param_id == "COM_OBL_RC_ACT")
        assert echo is not None and struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == bad
    # The wrong wire type is PX4's "param types mismatch": nothing set, nothing sent.
    client.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", 1e38, m.MAV_PARAM_TYPE_REAL32)
    assert await client.arecv("PARAM_VALUE", 0.5, cond=lambda p: p.param_id == "COM_OBL_RC_ACT") is None
    assert v.params["MIS_TAKEOFF_ALT"] == 2.5 and v.params["COM_OBL_RC_ACT"] == 0  # what it flies with
    assert v.param_refusals == 10
    assert any("MIS_TAKEOFF_ALT not used (kept 2.5)" in t for t in client.texts)
    # The table is intact: every parameter still comes back, each once, the last write reported.
    values = await _param_list(client)
    assert len(values) == len(v.params) == values["MIS_TAKEOFF_ALT"].param_count
    assert values["MIS_TAKEOFF_ALT"].param_value == pytest.approx(81.0)
    # A good value still goes through, and is used.
    client.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 4.0, m.MAV_PARAM_TYPE_REAL32)
    echo = await client.arecv("PARAM_VALUE", cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    assert echo.param_value == pytest.approx(4.0) and v.params["MIS_TAKEOFF_ALT"] == 4.0


async def test_unknown_parameter_gets_no_answer_and_no_statustext(client: Client) -> None:
    client.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    client.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, m.MAV_PARAM_TYPE_REAL32)
    assert await client.arecv(["PARAM_VALUE", "STATUSTEXT"], 0.6) is None  # PX4 only logs "unknown param"


COMMANDS = [
    m.MAV_CMD_COMPONENT_ARM_DISARM, m.MAV_CMD_DO_SET_MODE, m.MAV_CMD_SET_MESSAGE_INTERVAL,
    m.MAV_CMD_GET_MESSAGE_INTERVAL, m.MAV_CMD_REQUEST_MESSAGE, m.MAV_CMD_DO_REPOSITION,
    m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, m.MAV_CMD_DO_FLIGHTTERMINATION, m.MAV_CMD_NAV_TAKEOFF,
]


@pytest.mark.parametrize("bad", [NAN, INF, -1e38])
async def test_every_command_with_unusable_params_is_answered_denied(client: Client, fleet1: Fleet,
                                                                     bad: float) -> None:
    v = fleet1.vehicles[0]
    for command in COMMANDS:
        ack = await client.command(command, *([bad] * 7))
        assert ack is not None, command
        if command == m.MAV_CMD_NAV_TAKEOFF and math.isnan(bad):
            assert ack.result == m.MAV_RESULT_ACCEPTED  # NaN altitude is MAVLink's "default"
            assert (await client.command(m.MAV_CMD_DO_SET_MODE, 1, 4, 3)).result == m.MAV_RESULT_ACCEPTED
        else:
            assert ack.result == m.MAV_RESULT_DENIED, command
        for use_int in (False, True):  # COMMAND_INT carries x/y as integers, z as a float
            ack = await client.command(command, *([bad] * 4), 0, 0, bad, use_int=use_int)
            assert ack is not None, command
    # The remaining commands take NaN as "not given" and never raise either.
    for command in (m.MAV_CMD_NAV_LAND, m.MAV_CMD_NAV_RETURN_TO_LAUNCH, m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                    m.MAV_CMD_GET_HOME_POSITION, m.MAV_CMD_REQUEST_PROTOCOL_VERSION, 31000):
        assert await client.command(command, *([bad] * 7)) is not None, command
    assert v.command_errors == 0 and v.api_link.drops.handler_error == 0
    assert not v.armed
    assert any(t.endswith("not usable") for t in client.texts), client.texts


async def test_arm_disarm_with_an_unsupported_action_says_so(client: Client) -> None:
    ack = await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 2)
    assert ack.result == m.MAV_RESULT_DENIED
    assert any(t.startswith("Unsupported ARM_DISARM param: 2.000") for t in client.texts)
    # lroundf: 0.6 is an arm request, as in PX4.
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0.6)).result == m.MAV_RESULT_ACCEPTED
