"""Offboard: entry only with a live setpoint stream, and what the loss of it does
(COM_OF_LOSS_T, COM_OBL_RC_ACT), as real PX4 SITL does it.

Measured on PX4 SITL (v1.17, SIH): armed in Hold, DO_SET_MODE OFFBOARD without setpoints is
acked ACCEPTED but the vehicle stays in Hold, and a stream that begins later does not bring
OFFBOARD; with a stream, DO_SET_MODE enters OFFBOARD. When the stream stops, 1-2 s later (COM_OF_LOSS_T 1 s plus
the 1 Hz heartbeat) the heartbeat shows the fallback with system_status CRITICAL: COM_OBL_RC_ACT
0 (Position, which needs RC) -> AUTO.RTL, 4 -> AUTO.LAND, 5 -> AUTO.LOITER, with no Hold before
Return or Land; a resumed stream brings OFFBOARD back."""

from __future__ import annotations

import struct
import time

import pytest

from .gcs import Gcs, M, SetpointStream, mode_name
from .test_modes_commands import ACCEPTED, ARM, wait_armable

pytestmark = pytest.mark.timeout(180)

LOSS_T_S = 1.0  # COM_OF_LOSS_T, PX4's default
HEARTBEAT_PERIOD_S = 1.0


def _int_wire(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def _hover(gcs: Gcs) -> None:
    assert gcs.set_mode("AUTO.LOITER").result == ACCEPTED  # after a landing PX4 stays in Land
    wait_armable(gcs)
    assert gcs.command(ARM, 1).result == ACCEPTED
    assert gcs.takeoff().result == ACCEPTED
    assert gcs.wait_mode("AUTO.LOITER", 20.0) is not None


def _land(gcs: Gcs) -> None:
    assert gcs.command(M.MAV_CMD_NAV_LAND).result == ACCEPTED
    assert gcs.wait_armed(False, 40.0) is not None, "never disarmed after landing"


def _modes_after_loss(gcs: Gcs, seconds: float) -> list[tuple[float, str, int]]:
    t0 = time.monotonic()
    seen = []
    while time.monotonic() - t0 < seconds:
        hb = gcs.heartbeat()
        seen.append((round(time.monotonic() - t0, 2), mode_name(hb.custom_mode), hb.system_status))
    return seen


def test_offboard_needs_a_setpoint_stream_then_resumes_after_a_fallback(gcs: Gcs) -> None:
    _hover(gcs)
    ack = gcs.set_mode("OFFBOARD")
    assert ack is not None and ack.result == ACCEPTED  # PX4 acks it ...
    assert gcs.wait_mode("OFFBOARD", 2.5) is None  # ... and stays in Hold
    assert mode_name(gcs.heartbeat().custom_mode) == "AUTO.LOITER"
    with SetpointStream(gcs):
        assert gcs.wait_mode("OFFBOARD", 2.5) is None  # nothing was kept of that request
        assert gcs.set_mode("OFFBOARD").result == ACCEPTED
        assert gcs.wait_mode("OFFBOARD", 3.0) is not None, "no OFFBOARD with a setpoint stream"
    seen = _modes_after_loss(gcs, 4.0)
    fallback = [s for s in seen if s[1] != "OFFBOARD"]
    assert fallback, f"still OFFBOARD 4 s after the stream stopped: {seen}"
    t, mode, status = fallback[0]
    assert mode == "AUTO.RTL" and status == M.MAV_STATE_CRITICAL, seen  # COM_OBL_RC_ACT 0
    assert t <= LOSS_T_S + HEARTBEAT_PERIOD_S + 0.5, seen
    assert all(s[1] == "OFFBOARD" for s in seen if s[0] < LOSS_T_S - 0.2), seen
    with SetpointStream(gcs):
        hb = gcs.wait_mode("OFFBOARD", 3.0)
        assert hb is not None and hb.system_status == M.MAV_STATE_ACTIVE, "no OFFBOARD again"
        assert gcs.command(M.MAV_CMD_NAV_LAND).result == ACCEPTED
    assert gcs.wait_armed(False, 40.0) is not None


@pytest.mark.parametrize("action, fallback", [(4, "AUTO.LAND"), (5, "AUTO.LOITER")])
def test_offboard_loss_takes_the_com_obl_rc_act_fallback(gcs: Gcs, action: int, fallback: str) -> None:
    pv = gcs.param_set("COM_OBL_RC_ACT", _int_wire(action), M.MAV_PARAM_TYPE_INT32)
    assert pv is not None and struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == action
    try:
        _hover(gcs)
        with SetpointStream(gcs):
            time.sleep(0.5)
            assert gcs.set_mode("OFFBOARD").result == ACCEPTED
            assert gcs.wait_mode("OFFBOARD", 3.0) is not None
        seen = _modes_after_loss(gcs, 4.0)
        other = [s for s in seen if s[1] != "OFFBOARD"]
        assert other and other[0][1] == fallback and other[0][2] == M.MAV_STATE_CRITICAL, seen
        assert other[0][0] <= LOSS_T_S + HEARTBEAT_PERIOD_S + 0.5, seen
        assert all(s[1] == fallback for s in other), seen  # no Hold before Land
        _land(gcs)
    finally:
        gcs.param_set("COM_OBL_RC_ACT", _int_wire(0), M.MAV_PARAM_TYPE_INT32)
