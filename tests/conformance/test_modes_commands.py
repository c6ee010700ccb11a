"""HEARTBEAT identity and mode numbers, COMMAND_ACK results and addressing, arming rules.

Expected values are what real PX4 SITL (v1.17, SIH) answered to the same pymavlink ground
station; each test runs on both backends."""

from __future__ import annotations

import pytest

from .gcs import Gcs, M, custom_mode, mode_name

pytestmark = pytest.mark.timeout(120)

ACCEPTED, TEMPORARILY_REJECTED, UNSUPPORTED = (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED,
                                               M.MAV_RESULT_UNSUPPORTED)
ARM, FORCE = M.MAV_CMD_COMPONENT_ARM_DISARM, 21196
PREARM_OK = M.MAV_SYS_STATUS_PREARM_CHECK


def wait_armable(gcs: Gcs, timeout_s: float = 30.0) -> None:
    m = gcs.recv("SYS_STATUS", timeout_s, cond=lambda m: m.onboard_control_sensors_health & PREARM_OK)
    assert m is not None, f"SYS_STATUS never showed the pre-arm checks passing within {timeout_s} s"


def test_heartbeat_identity_and_boot_mode(gcs: Gcs) -> None:
    hb = gcs.heartbeat()
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert mode_name(hb.custom_mode) == "AUTO.LOITER"  # PX4 SITL boots in Hold once it has a position
    assert hb.custom_mode == 0x03040000
    assert hb.system_status == M.MAV_STATE_STANDBY


# Every mode is accepted while disarmed (UserModeIntention: "Always allow mode change while
# disarmed"), OFFBOARD without any setpoint too; the heartbeat then shows its number.
MODES = ["POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO", "OFFBOARD", "AUTO.MISSION", "AUTO.RTL",
         "AUTO.LAND", "AUTO.TAKEOFF", "AUTO.LOITER"]


@pytest.mark.parametrize("mode", MODES)
def test_mode_change_while_disarmed_and_its_number(gcs: Gcs, mode: str) -> None:
    ack = gcs.set_mode(mode)
    assert ack is not None and ack.result == ACCEPTED, ack
    hb = gcs.wait_mode(mode, 3.0)
    assert hb is not None, f"heartbeat never showed {mode} ({custom_mode(mode):#010x})"


def test_unknown_command_is_unsupported_and_acks_go_to_the_sender(gcs: Gcs) -> None:
    ack = gcs.command(31010, 1)  # MAV_CMD_USER_1: nothing on PX4 handles it
    assert ack is not None and ack.result == UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (245, 190)
    gcs.mav.srcSystem, gcs.mav.srcComponent = 200, 191  # another ground station on the link
    ack = gcs.command(31010, 1)
    assert ack is not None and ack.result == UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (200, 191)


def test_arm_refused_in_land_even_forced(gcs: Gcs) -> None:
    wait_armable(gcs)
    assert gcs.set_mode("AUTO.LAND").result == ACCEPTED
    assert gcs.wait_mode("AUTO.LAND", 3.0) is not None
    assert gcs.command(ARM, 1).result == TEMPORARILY_REJECTED
    assert gcs.command(ARM, 1, FORCE).result == TEMPORARILY_REJECTED
    assert gcs.wait_armed(False, 1.5) is not None
    assert gcs.set_mode("AUTO.LOITER").result == ACCEPTED


def test_arm_and_disarm_on_the_ground(gcs: Gcs) -> None:
    assert gcs.wait_mode("AUTO.LOITER", 3.0) is not None
    wait_armable(gcs)
    assert gcs.command(ARM, 1).result == ACCEPTED
    hb = gcs.wait_armed(True, 3.0)
    assert hb is not None and hb.system_status == M.MAV_STATE_ACTIVE
    assert gcs.command(ARM, 0).result == ACCEPTED
    assert gcs.wait_armed(False, 3.0) is not None


def test_takeoff_hold_rtl_land_and_auto_disarm(gcs: Gcs) -> None:
    """Takeoff climbs in AUTO.TAKEOFF and holds (AUTO.LOITER) at MIS_TAKEOFF_ALT (2.5 m); in the
    air a plain disarm is refused; Return and Land are accepted and shown; landed, the vehicle
    disarms itself after COM_DISARM_LAND (2 s)."""
    wait_armable(gcs)
    assert gcs.command(ARM, 1).result == ACCEPTED
    ack = gcs.takeoff()
    assert ack is not None and ack.result == ACCEPTED
    assert gcs.wait_mode("AUTO.TAKEOFF", 3.0) is not None
    assert gcs.wait_mode("AUTO.LOITER", 20.0) is not None, "takeoff never ended in Hold"
    # PX4's navigator hands over to Hold before the altitude is reached (at 1.3-2.0 m, measured),
    # and Hold climbs on towards it: 3 s later PX4 was at 2.1-2.9 m, once only at 2.00 m (from
    # 1.73 m, in a full make test run), so the bound is the takeoff's, not the climb's. The 3 s
    # are the vehicle's (time_boot_ms): PX4 SITL's lockstep clock runs slow when starved (1.79 m
    # 3 s of wall clock after 1.39 m at load 15).
    first = gcs.position()
    first_z = first.z
    later = gcs.recv("LOCAL_POSITION_NED", 20.0,
                     cond=lambda m: m.time_boot_ms - first.time_boot_ms >= 3000)
    assert later is not None, "the vehicle's clock did not advance 3 s within 20 s"
    z = later.z
    assert -2.9 < z < -1.8, f"held at {-z:.2f} m (Hold began at {-first_z:.2f} m), MIS_TAKEOFF_ALT 2.5 m"
    assert gcs.command(ARM, 0).result == TEMPORARILY_REJECTED  # not landed
    assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == ACCEPTED
    assert gcs.wait_mode("AUTO.RTL", 3.0) is not None
    assert gcs.command(M.MAV_CMD_NAV_LAND).result == ACCEPTED
    assert gcs.wait_mode("AUTO.LAND", 3.0) is not None
    hb = gcs.wait_armed(False, 30.0)
    assert hb is not None, "never disarmed after landing"
    m = gcs.recv("EXTENDED_SYS_STATE", 2.0)
    assert m is not None and m.landed_state == M.MAV_LANDED_STATE_ON_GROUND
