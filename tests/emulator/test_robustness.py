"""Bad input never stops the emulator: it counts what it drops and keeps answering."""

from __future__ import annotations

import asyncio
import math
import random
import socket

import pytest
from pymavlink.dialects.v20 import common as m

from sim.emulator import Fleet

from .conftest import Client

pytestmark = pytest.mark.timeout(30)


def _frame(mav: m.MAVLink, msg: m.MAVLink_message, force_mavlink1: bool = False) -> bytes:
    return bytes(msg.pack(mav, force_mavlink1=force_mavlink1))


async def test_garbage_is_counted_and_vehicle_still_answers(client: Client, fleet1: Fleet) -> None:
    v = fleet1.vehicles[0]
    link = v.api_link
    rng = random.Random(1)
    other = m.MAVLink(None, 245, 190)
    good_cmd = other.command_long_encode(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)
    good = _frame(other, good_cmd)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(_frame(other, other.heartbeat_encode(6, 8, 0, 0, 0)))
    unknown[7:10] = (60000).to_bytes(3, "little")  # a message id nobody defines
    for_other = _frame(other, other.command_long_encode(9, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    v1 = _frame(other, other.command_long_encode(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
                force_mavlink1=True)
    attacks = [
        bytes(rng.getrandbits(8) for _ in range(300)),
        bytes(bad_crc),
        good[: len(good) // 2],  # truncated
        bytes(unknown),
        for_other,
        v1,
        b"\xfd\xff" + bytes(20),  # header claiming 255 bytes
        bytes(20000),  # oversize
    ]
    target = ("127.0.0.1", v.config.api_bind_port)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        # A flood, in bursts the socket buffer can hold (the test shares the emulator's loop).
        for _ in range(200):
            for a in attacks:
                s.sendto(a, target)
            for _ in range(2):
                s.sendto(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 600))), target)
            await asyncio.sleep(0.002)
    ack = await client.command(m.MAV_CMD_DO_SET_SERVO, 1, 1500, timeout_s=3.0)
    assert ack is not None and ack.result == m.MAV_RESULT_UNSUPPORTED
    d = link.drops
    assert d.bad_crc >= 200 and d.truncated >= 200 and d.unknown_id >= 200
    assert d.other_system >= 200 and d.mavlink1 >= 200 and d.oversize >= 200 and d.handler_error == 0
    assert not v.armed  # neither the MAVLink1 nor the other-system arm command was obeyed
    assert fleet1.overruns < 50
    hb = await client.arecv("HEARTBEAT", 2.0)
    assert hb is not None


async def test_invalid_setpoints_are_ignored_like_px4(client: Client, fleet1: Fleet) -> None:
    v = fleet1.vehicles[0]
    # Nothing set, FORCE with acceleration, unsupported frame: none is proof of life.
    client.mav.set_position_target_local_ned_send(0, 1, 1, m.MAV_FRAME_LOCAL_NED, 0x1FF, *([0.0] * 11))
    client.mav.set_position_target_local_ned_send(0, 1, 1, m.MAV_FRAME_LOCAL_NED, 3135 | 512, *([0.0] * 11))
    client.mav.set_position_target_local_ned_send(0, 1, 1, m.MAV_FRAME_LOCAL_OFFSET_NED, 2503, *([0.0] * 11))
    ack = await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    ack = await client.command(m.MAV_CMD_DO_SET_MODE, 1, 6)
    assert ack.result == m.MAV_RESULT_ACCEPTED and v.mode.name != "OFFBOARD"  # as PX4: acked, not entered
    assert any("invalid" in t for t in client.texts) and any("force" in t for t in client.texts)
    # Position x without y is PX4-invalid but still proof of life (see the next test).
    client.mav.set_position_target_local_ned_send(0, 1, 1, m.MAV_FRAME_LOCAL_NED, 0b110111111110, 5.0,
                                                  *([0.0] * 10))
    ack = await client.command(m.MAV_CMD_DO_SET_MODE, 1, 6)
    assert ack.result == m.MAV_RESULT_ACCEPTED and v.mode.name == "OFFBOARD"


async def test_invalid_setpoint_is_proof_of_life_and_flown_as_px4s_failsafe_brake(client: Client,
                                                                                    fleet1: Fleet) -> None:
    """x without y is invalid for PositionControl: PX4 keeps OFFBOARD (the setpoint is still
    proof of life) and flies generateFailsafeSetpoint, a brake to zero velocity."""
    v = fleet1.vehicles[0]
    climb_north = (m.MAV_FRAME_LOCAL_NED, 2503, 0, 0, 0, 1.5, 0, -1.0, 0, 0, 0, 0, 0)  # velocity + yaw
    x_only = (m.MAV_FRAME_LOCAL_NED, 0b110111111110, 50.0, *([0.0] * 10))  # x = 50 m, nothing else
    current = [climb_north]

    async def stream() -> None:
        while True:
            client.mav.set_position_target_local_ned_send(0, 1, 1, *current[0])
            await asyncio.sleep(0.05)
    streamer = asyncio.ensure_future(stream())
    try:
        await asyncio.sleep(0.2)
        assert (await client.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)).result == m.MAV_RESULT_ACCEPTED
        assert (await client.command(m.MAV_CMD_DO_SET_MODE, 1, 6)).result == m.MAV_RESULT_ACCEPTED
        await asyncio.sleep(2.5)
        assert v.body.vel_ned_mps[0] > 0.9 and v.body.pos_ned_m[2] < -1.0  # flying north and up
        north_at_switch, down_at_switch = v.body.pos_ned_m[0], v.body.pos_ned_m[2]
        current[0] = x_only
        await asyncio.sleep(3.0)  # PX4's tilt response (0.3 s) and SIH drag: ~2.5 s to a stop
        assert v.mode.name == "OFFBOARD" and not v.failsafe
        sp = v.active_setpoint
        assert sp is not None and sp.pos_ned_m[0] == 50.0 and math.isnan(sp.pos_ned_m[1])
        assert v.controller.vel_sp_mps == (0.0, 0.0, 0.0)  # the brake, not a flight to x = 50
        # Nearly stopped: the velocity integrator that held 1.5 m/s against SIH's drag unwinds
        # slowly (MPC_XY_VEL_I_ACC 0.4), as on PX4.
        assert math.hypot(*v.body.vel_ned_mps) < 0.2
        assert 0.2 < v.body.pos_ned_m[0] - north_at_switch < 2.0  # stopped within braking distance
        assert abs(v.body.pos_ned_m[2] - down_at_switch) < 0.6
    finally:
        streamer.cancel()
