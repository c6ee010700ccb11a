"""Requests PX4 answers and the emulator used to leave hanging (pymavlink and MAVSDK clients):
missions, FTP, PROTOCOL_VERSION, FLIGHT_INFORMATION, DO_REPOSITION, a takeoff below the
current altitude, POSCTL without RC, and where several vehicles stand without a scenario."""

from __future__ import annotations

import math
import struct
import time

import pytest
from mavsdk.asyncio.plugins.ftp import FtpAsync, FtpError
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode as SdkMode
from pymavlink.dialects.v20 import common as m

from sim.emulator import Fleet
from sim.emulator.geo import LocalProjection
from sim.emulator.services import FTP_ERR_FILE_NOT_FOUND, FTP_ERR_INVALID_SESSION, FTP_ERR_UNKNOWN_COMMAND, FTP_NAK

from .conftest import Client, Drone, free_ports, wait_for

pytestmark = pytest.mark.timeout(40)
NAN = math.nan


async def test_mission_download_of_every_plan_type_gets_count_zero(client: Client) -> None:
    for mission_type in (m.MAV_MISSION_TYPE_MISSION, m.MAV_MISSION_TYPE_FENCE, m.MAV_MISSION_TYPE_RALLY):
        client.mav.mission_request_list_send(1, 1, mission_type)
        count = await client.arecv("MISSION_COUNT", 1.0, cond=lambda c: c.mission_type == mission_type)
        assert count is not None and count.count == 0
        assert (count.target_system, count.target_component) == (245, 190)
        client.mav.mission_ack_send(1, 1, m.MAV_MISSION_ACCEPTED, mission_type)  # ends the download
    client.mav.mission_clear_all_send(1, 1, m.MAV_MISSION_TYPE_ALL)
    ack = await client.arecv("MISSION_ACK", 1.0)
    assert ack is not None and ack.type == m.MAV_MISSION_ACCEPTED


def _ftp(seq: int, opcode: int, data: bytes = b"") -> list[int]:
    header = struct.pack("<HBBBBBBI", seq, 0, opcode, len(data), 0, 0, 0, 0)
    return list((header + data).ljust(251, b"\0"))


async def test_ftp_is_naked_at_once_so_a_gcs_falls_back(client: Client) -> None:
    cases = [(4, b"@PARAM/param.pck\0", FTP_NAK, FTP_ERR_FILE_NOT_FOUND),  # OpenFileRO: MAVProxy's param fetch
             (3, b"/\0", FTP_NAK, FTP_ERR_FILE_NOT_FOUND),  # ListDirectory
             (5, b"", FTP_NAK, FTP_ERR_INVALID_SESSION),  # ReadFile without a session
             (99, b"", FTP_NAK, FTP_ERR_UNKNOWN_COMMAND),
             (2, b"", 128, None)]  # ResetSessions: ACK
    for seq, (opcode, data, reply_opcode, error) in enumerate(cases, start=10):
        client.mav.file_transfer_protocol_send(0, 1, 1, _ftp(seq, opcode, data))
        reply = await client.arecv("FILE_TRANSFER_PROTOCOL", 1.0)
        assert reply is not None, opcode
        body = bytes(reply.payload)
        r_seq, _, r_opcode, size, req_opcode = struct.unpack_from("<HBBBB", body)
        assert (r_seq, r_opcode, req_opcode) == (seq + 1, reply_opcode, opcode)
        assert (reply.target_system, reply.target_component) == (245, 190)
        if error is not None:
            assert size == 1 and body[12] == error


async def test_protocol_version_and_flight_information(client: Client) -> None:
    for ask in ((m.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1), (m.MAV_CMD_REQUEST_MESSAGE, 300)):
        client.flush()
        ack = await client.command(ask[0], ask[1])
        assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED
        pv = await client.arecv("UNKNOWN_300", 1.0)  # pymavlink has no PROTOCOL_VERSION class
        assert pv is not None
        frame = bytes(pv.data)  # the whole MAVLink 2 frame: 10 header bytes, then the payload
        assert frame[0] == 0xFD and frame[7:10] == (300).to_bytes(3, "little")
        payload = frame[10:10 + frame[1]].ljust(22, b"\0")  # MAVLink 2 trims trailing zeros
        version, min_version, max_version = struct.unpack("<HHH", payload[:6])
        assert (version, min_version, max_version) == (200, 100, 200)
    ack = await client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_FLIGHT_INFORMATION)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    info = await client.arecv("FLIGHT_INFORMATION", 1.0)
    assert info is not None and (info.flight_uuid, info.arming_time_utc) == (0, 0)
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == m.MAV_RESULT_ACCEPTED
    await client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_FLIGHT_INFORMATION)
    info = await client.arecv("FLIGHT_INFORMATION", 1.0)
    assert info.flight_uuid == 1 and abs(info.arming_time_utc / 1e6 - time.time()) < 5.0


async def test_posctl_needs_rc_so_it_is_refused_only_while_armed(client: Client, fleet1: Fleet) -> None:
    v = fleet1.vehicles[0]
    posctl = (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3)
    assert (await client.command(m.MAV_CMD_DO_SET_MODE, *posctl)).result == m.MAV_RESULT_ACCEPTED
    assert v.mode.name == "POSCTL"
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == m.MAV_RESULT_TEMPORARILY_REJECTED
    assert (await client.command(m.MAV_CMD_DO_SET_MODE, 1, 4, 3)).result == m.MAV_RESULT_ACCEPTED
    assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == m.MAV_RESULT_ACCEPTED
    assert (await client.command(m.MAV_CMD_DO_SET_MODE, *posctl)).result == m.MAV_RESULT_TEMPORARILY_REJECTED
    assert v.mode.name == "AUTO_LOITER"


async def test_takeoff_below_current_altitude_and_reposition(client: Client, fleet1: Fleet) -> None:
    v = fleet1.vehicles[0]
    await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert (await client.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)).result == m.MAV_RESULT_ACCEPTED
    assert await client.arecv("HEARTBEAT", 8.0,
                              cond=lambda h: h.custom_mode == 4 << 16 | 3 << 24 and v.body.pos_ned_m[2] < -2.2)
    home_amsl = v.home_global()[2]
    # 1 m above home is below the 2.5 m hover: PX4 accepts, complains and does not descend.
    client.texts.clear()
    ack = await client.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, home_amsl + 1.0)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    lowest: list[float] = []
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        lp = await client.arecv("LOCAL_POSITION_NED", 0.5)
        lowest.append(lp.z)
    assert "Already higher than takeoff altitude" in client.texts
    assert max(lowest) < -2.2 and v.mode.name == "AUTO_LOITER"
    # DO_REPOSITION without the change-mode flag is unsupported, as in Commander.
    repositioned = await client.command(m.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, NAN, NAN, NAN)
    assert repositioned.result == m.MAV_RESULT_UNSUPPORTED
    # QGroundControl's "go to location": COMMAND_INT, 8 m north, 4 m above home.
    lat, lon = LocalProjection(v.origin).to_global(8.0, 0.0)
    client.mav.command_int_send(1, 1, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m.MAV_CMD_DO_REPOSITION, 0, 0,
                                -1, m.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, NAN, int(lat * 1e7), int(lon * 1e7), 4.0)
    ack = await client.arecv("COMMAND_ACK", 2.0, cond=lambda a: a.command == m.MAV_CMD_DO_REPOSITION)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    fastest = 0.0
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        lp = await client.arecv("LOCAL_POSITION_NED", 0.5)
        fastest = max(fastest, math.hypot(lp.vx, lp.vy))
        if math.dist((lp.x, lp.y, lp.z), (8.0, 0.0, -4.0)) < 0.3 and math.hypot(lp.vx, lp.vy) < 0.1:
            break
    assert math.dist(v.body.pos_ned_m, (8.0, 0.0, -4.0)) < 0.3
    assert 2.0 < fastest <= v.params["MPC_XY_CRUISE"] + 0.2
    assert v.mode.name == "AUTO_LOITER"


def test_count_without_scenario_spreads_vehicles_as_sitl_does() -> None:
    fleet = Fleet(3, free_ports(3))
    assert [v.world_pos_ned_m for v in fleet.vehicles] == [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (6.0, 0.0, 0.0)]
    lats = [v.global_position()[0] for v in fleet.vehicles]
    assert lats[0] < lats[1] < lats[2]


async def test_mavsdk_downloads_empty_plans_falls_back_from_ftp_and_goes_to_a_location(
        flying: tuple[Fleet, Drone]) -> None:
    fleet, drone = flying
    v = fleet.vehicles[0]
    mission = MissionRawAsync(drone.system)
    t0 = time.monotonic()
    assert list(await mission.download_mission()) == []
    assert list(await mission.download_geofence()) == []
    assert time.monotonic() - t0 < 2.0  # answered, not timed out
    t0 = time.monotonic()
    with pytest.raises(FtpError):
        await FtpAsync(drone.system).list_directory("/")
    assert time.monotonic() - t0 < 2.0
    lat, lon = LocalProjection(v.origin).to_global(0.0, -6.0)
    await drone.action.goto_location(lat, lon, v.home_global()[2] + 3.0, NAN)

    async def there() -> bool:
        pv = await drone.telemetry.position_velocity_ned()
        p = pv.position
        return math.dist((p.north_m, p.east_m, p.down_m), (0.0, -6.0, -3.0)) < 0.3
    assert await wait_for(there, 8.0)
    assert await drone.telemetry.flight_mode() == SdkMode.HOLD
