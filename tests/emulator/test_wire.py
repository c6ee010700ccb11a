"""pymavlink-level checks: heartbeat/mode encoding, acks, parameters, intervals."""

from __future__ import annotations

import math
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m

from sim.emulator import Fleet
from sim.emulator.modes import FlightMode, decode_custom_mode, encode_custom_mode

from .conftest import Client, free_ports

pytestmark = pytest.mark.timeout(30)


def test_custom_mode_encoding_matches_px4() -> None:
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16 == 393216
    assert FlightMode.POSCTL.custom_mode == 3 << 16
    assert FlightMode.AUTO_TAKEOFF.custom_mode == 4 << 16 | 2 << 24
    assert FlightMode.AUTO_LOITER.custom_mode == 4 << 16 | 3 << 24
    assert FlightMode.AUTO_RTL.custom_mode == 4 << 16 | 5 << 24
    assert FlightMode.AUTO_LAND.custom_mode == 4 << 16 | 6 << 24
    assert decode_custom_mode(encode_custom_mode(4, 6)) == (4, 6)


async def test_heartbeat_is_px4_quadrotor(client: Client) -> None:
    hb = await client.arecv("HEARTBEAT")
    assert hb.type == m.MAV_TYPE_QUADROTOR and hb.autopilot == m.MAV_AUTOPILOT_PX4
    assert hb.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == FlightMode.AUTO_LOITER.custom_mode
    assert hb.system_status == m.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


async def test_acks_go_to_sender_and_unknown_is_unsupported(client: Client) -> None:
    ack = await client.command(m.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert ack is not None and ack.result == m.MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (245, 190)
    # Commands for another system are ignored, not answered.
    assert await client.command(m.MAV_CMD_DO_SET_SERVO, 1, 1500, target=7, timeout_s=0.5) is None


async def test_offboard_needs_fresh_setpoints_when_armed(client: Client, fleet1: Fleet) -> None:
    ack = await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    ack = await client.command(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    # PX4 SITL acks it ACCEPTED and stays in its mode (measured): nothing changes.
    assert ack.result == m.MAV_RESULT_ACCEPTED and fleet1.vehicles[0].mode.name == "AUTO_LOITER"
    client.mav.set_position_target_local_ned_send(0, 1, 1, m.MAV_FRAME_LOCAL_NED, 3576, 0, 0, -1, 0, 0, 0,
                                                   0, 0, 0, 0, 0)
    ack = await client.command(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, use_int=True)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    hb = await client.arecv("HEARTBEAT", cond=lambda h: h.custom_mode == FlightMode.OFFBOARD.custom_mode)
    assert hb is not None and hb.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED
    assert fleet1.vehicles[0].mode is FlightMode.OFFBOARD


async def test_arm_rules(client: Client, fleet1: Fleet) -> None:
    v = fleet1.vehicles[0]
    assert (await client.command(m.MAV_CMD_NAV_LAND)).result == m.MAV_RESULT_ACCEPTED
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == m.MAV_RESULT_TEMPORARILY_REJECTED
    # Forcing (21196) does not arm into Land either: PX4 SITL refused it (measured).
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)).result == m.MAV_RESULT_TEMPORARILY_REJECTED
    assert not v.armed
    assert (await client.command(m.MAV_CMD_DO_SET_MODE, 1, 4, 3)).result == m.MAV_RESULT_ACCEPTED
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == m.MAV_RESULT_ACCEPTED
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0)).result == m.MAV_RESULT_ACCEPTED
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == m.MAV_RESULT_ACCEPTED
    assert (await client.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
            ).result == m.MAV_RESULT_ACCEPTED
    alt = await client.arecv("LOCAL_POSITION_NED", 5.0, cond=lambda p: p.z < -1.0)
    assert alt is not None
    # In the air: a plain disarm is refused, a forced one is not.
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0)).result == m.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("not landed" in t for t in client.texts)
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)).result == m.MAV_RESULT_ACCEPTED
    assert not v.armed
    assert (await client.command(m.MAV_CMD_DO_SET_MODE, 1, 4, 7)).result == m.MAV_RESULT_TEMPORARILY_REJECTED


async def test_parameters(client: Client) -> None:
    client.mav.param_request_list_send(1, 1)
    values = {}
    while True:
        pv = await client.arecv("PARAM_VALUE", 1.0)
        if pv is None:
            break
        values[pv.param_id] = pv
    for name in ("MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "MPC_XY_VEL_MAX",
                 "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR", "MPC_TILTMAX_AIR", "NAV_ACC_RAD"):
        assert name in values, name
    assert len(values) == values["MIS_TAKEOFF_ALT"].param_count
    assert values["MIS_TAKEOFF_ALT"].param_type == m.MAV_PARAM_TYPE_REAL32
    assert values["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
    obl = values["COM_OBL_RC_ACT"]
    assert obl.param_type == m.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", obl.param_value))[0] == 0  # bytewise, as PX4

    client.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 7.5, m.MAV_PARAM_TYPE_REAL32)
    pv = await client.arecv("PARAM_VALUE", cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    assert pv.param_value == pytest.approx(7.5)
    wire = struct.unpack("<f", struct.pack("<i", 4))[0]
    client.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", wire, m.MAV_PARAM_TYPE_INT32)
    pv = await client.arecv("PARAM_VALUE", cond=lambda p: p.param_id == "COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4
    client.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    pv = await client.arecv("PARAM_VALUE", cond=lambda p: p.param_id == "MIS_TAKEOFF_ALT")
    assert pv.param_value == pytest.approx(7.5)


async def _rate_hz(client: Client, msg_type: str, window_s: float = 2.0) -> float:
    """Rate from the arrival times over the window: counting messages in a window would be off
    by one message either way depending on phase (a 5 Hz stream reads 4 or 6 in 1 s)."""
    client.flush()
    start, arrivals = time.monotonic(), []
    while time.monotonic() - start < window_s:
        if await client.arecv(msg_type, 0.2) is not None:
            arrivals.append(time.monotonic())
    if len(arrivals) < 2:
        return len(arrivals) / window_s  # one stray message still counts as "not off"
    return (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])


async def test_message_interval_and_request(client: Client) -> None:
    assert 4.5 <= await _rate_hz(client, "SYS_STATUS") <= 5.5  # PX4's onboard default, 5 Hz
    ack = await client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_SYS_STATUS, 50_000)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    assert 17.0 <= await _rate_hz(client, "SYS_STATUS") <= 23.0
    ack = await client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_SYS_STATUS, -1)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    assert await _rate_hz(client, "SYS_STATUS", 0.6) == 0.0
    ack = await client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    av = await client.arecv("AUTOPILOT_VERSION", 1.0)
    assert av is not None and av.capabilities & m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    ack = await client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    assert await client.arecv("HOME_POSITION", 1.0) is not None
    ack = await client.command(m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == m.MAV_RESULT_ACCEPTED


async def test_timesync_is_answered(client: Client) -> None:
    client.mav.timesync_send(0, 123456789)
    ts = await client.arecv("TIMESYNC", cond=lambda t: t.ts1 == 123456789 and t.tc1 != 0)
    assert ts is not None


async def test_several_vehicles_have_own_ids_and_ports() -> None:
    ports = free_ports(3)
    async with Fleet(3, ports, starts_ned_m=[(0, 0, 0), (0, 10, 0), (20, 0, 0)]) as fleet:
        clients = [Client(ports.api_remote + i) for i in range(3)]
        try:
            lat = []
            for i, c in enumerate(clients):
                hb = await c.connected()
                assert hb.get_srcSystem() == i + 1
                gp = await c.arecv("GLOBAL_POSITION_INT")
                lp = await c.arecv("LOCAL_POSITION_NED")
                assert abs(lp.x) < 0.01 and abs(lp.y) < 0.01  # local frame is each vehicle's own start
                lat.append((gp.lat, gp.lon))
            assert lat[1][1] > lat[0][1] and lat[2][0] > lat[0][0]
            assert fleet.vehicles[2].world_pos_ned_m[0] == pytest.approx(20.0)
        finally:
            for c in clients:
                c.close()


def test_fleet_runs_in_a_background_thread() -> None:
    ports = free_ports(2)
    fleet = Fleet(2, ports)
    fleet.start_in_thread()
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports.api_remote + 1}", dialect="common")
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0)
        assert hb is not None and hb.get_srcSystem() == 2
        conn.close()
        assert fleet.steps > 0
    finally:
        fleet.stop_thread()
    assert fleet.vehicles[0].api_link.local_port is None  # sockets closed
