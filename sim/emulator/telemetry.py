"""Vehicle state -> the MAVLink messages PX4 sends (building only: no timing, no packing).

Every message the emulator sends is built here, streamed or replied, so there is one place
that knows PX4's field choices (src/modules/mavlink/streams/*.hpp): SYS_STATUS sets the sensor
bits MAVSDK's health checks read, ODOMETRY carries body-frame velocity, GLOBAL_POSITION_INT
altitude is AMSL with relative_alt above home.  Messages are plain pymavlink message objects;
the link that sends one packs it with its own sequence number.  This module reads the vehicle
through the small ``VehicleView`` protocol and never imports vehicle.py: dependencies go one way.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink2

from .battery import Battery
from .dynamics import Body, Controller, Setpoint, attitude_rad, quaternion
from .modes import FlightMode, heartbeat_base_mode
from .params import Params, encode_wire_value

__all__ = [
    "PX4_VERSION", "Telemetry", "VehicleView", "command_ack", "message_interval", "param_value",
    "protocol_version", "statustext", "timesync_reply",
]

M = mavlink2
Message = mavlink2.MAVLink_message
_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY
)
_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0, FIRMWARE_VERSION_TYPE_OFFICIAL
MSG_ID_PROTOCOL_VERSION = 300  # WIP in minimal.xml, so pymavlink has no class for it
_NAN = float("nan")
_NAN_COV = [_NAN] + [0.0] * 20
_UINT16_MAX = 65535
# BATTERY_STATUS.charge_state for battery_status_s::warning NONE, LOW, CRITICAL, EMERGENCY.
_CHARGE_STATE = (M.MAV_BATTERY_CHARGE_STATE_OK, M.MAV_BATTERY_CHARGE_STATE_LOW,
                 M.MAV_BATTERY_CHARGE_STATE_CRITICAL, M.MAV_BATTERY_CHARGE_STATE_EMERGENCY)
BATTERY_WARNING_CRITICAL = 2


class VehicleView(Protocol):
    """What the message builders read from a vehicle."""

    sysid: int
    time_s: float
    armed: bool
    failsafe: bool
    mode: FlightMode
    battery: Battery
    body: Body
    controller: Controller
    active_setpoint: Setpoint | None
    home_ned_m: tuple[float, float, float]
    params: Params
    gps_ok: bool
    battery_warning: int
    gps_skew_s: float
    flight_uuid: int
    armed_utc_us: int
    takeoff_utc_us: int

    def arming_check(self) -> str | None: ...
    def position_valid(self) -> bool: ...
    def global_position(self) -> tuple[float, float, float]: ...
    def reported_boot_s(self) -> float: ...
    def home_global(self) -> tuple[float, float, float]: ...
    def relative_alt_m(self) -> float: ...
    def reported_pos_ned_m(self) -> list[float]: ...
    def reported_vel_ned_mps(self) -> list[float]: ...
    def landed_state(self) -> int: ...
    def thrust_ratio(self) -> float: ...


def _nan_mask(values: tuple[float, ...], bits: tuple[int, ...]) -> int:
    return sum(b for v, b in zip(values, bits) if v != v)


# ---- replies ------------------------------------------------------------------------------
def command_ack(command: int, result: int, target_system: int, target_component: int) -> Message:
    return M.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)


def statustext(severity: int, text: str) -> Message:
    return M.MAVLink_statustext_message(severity, text.encode()[:50])


def param_value(params: Params, name: str) -> Message:
    """PARAM_VALUE as PX4's send_param fills it (INT32 values bytewise)."""
    spec = params.spec(name)
    return M.MAVLink_param_value_message(name.encode(), encode_wire_value(params.reported(name), spec.type),
                                         spec.type, len(params), params.index(name))


def timesync_reply(now_ns: int, ts1: int) -> Message:
    return M.MAVLink_timesync_message(now_ns, ts1)


def message_interval(msg_id: int, interval_us: int) -> Message:
    return M.MAVLink_message_interval_message(msg_id, interval_us)


class _ProtocolVersion(mavlink2.MAVLink_message):
    """PROTOCOL_VERSION (300), which pymavlink does not generate; CRC extra 217 is computed
    from the field list of minimal.xml as mavgen does."""

    id = MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217

    def __init__(self) -> None:
        super().__init__(MSG_ID_PROTOCOL_VERSION, "PROTOCOL_VERSION")
        self._fieldnames = []
        self._payload = struct.pack("<HHH8s8s", 200, 100, 200, bytes(8), bytes(8))

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self._payload, force_mavlink1=force_mavlink1)


def protocol_version() -> Message:
    """What PX4's Mavlink::send_protocol_version sends on MAVLink 2: version 200, min 100,
    max 200 (the git hashes are zero here)."""
    return _ProtocolVersion()


# ---- streams ------------------------------------------------------------------------------
class Telemetry:
    """Builds one vehicle's streamed messages on demand; `build(msg_id)` is what links stream."""

    def __init__(self, vehicle: VehicleView) -> None:
        self.v = vehicle
        self._builders: dict[int, Callable[[], Message | None]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            M.MAVLINK_MSG_ID_TIMESYNC: self.timesync_request,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.position_target_local_ned,
            M.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            M.MAVLINK_MSG_ID_ODOMETRY: self.odometry,
            M.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            M.MAVLINK_MSG_ID_FLIGHT_INFORMATION: self.flight_information,
            MSG_ID_PROTOCOL_VERSION: protocol_version,
        }

    def can_build(self, msg_id: int) -> bool:
        return msg_id in self._builders

    def build(self, msg_id: int) -> Message | None:
        builder = self._builders.get(msg_id)
        return builder() if builder else None

    # ---- helpers -----------------------------------------------------------
    def _ms(self) -> int:
        return int(self.v.reported_boot_s() * 1000) & 0xFFFFFFFF

    def _us(self) -> int:
        return int(self.v.reported_boot_s() * 1e6)

    def _attitude(self) -> tuple[float, float, float]:
        b = self.v.body
        return attitude_rad(b.acc_ned_mps2, b.yaw_rad)

    # ---- messages ------------------------------------------------------------
    def heartbeat(self) -> Message:
        v = self.v
        if v.armed:
            status = M.MAV_STATE_CRITICAL if v.failsafe else M.MAV_STATE_ACTIVE
        else:
            status = M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, heartbeat_base_mode(v.mode, v.armed),
            v.mode.custom_mode, status, 3)

    def sys_status(self) -> Message:
        """Health bits as PX4's SYS_STATUS stream fills them from the health report: GPS
        unhealthy without a fix, AHRS (local_position_estimate) unhealthy once the estimator
        gave up dead-reckoning, battery unhealthy from the critical warning on."""
        v = self.v
        health = _SENSORS
        if not v.gps_ok:
            health &= ~M.MAV_SYS_STATUS_SENSOR_GPS
        if not v.position_valid():
            health &= ~M.MAV_SYS_STATUS_AHRS
        if v.battery_warning >= BATTERY_WARNING_CRITICAL:
            health &= ~M.MAV_SYS_STATUS_SENSOR_BATTERY
        if v.arming_check() is None:
            health |= M.MAV_SYS_STATUS_PREARM_CHECK
        present = _SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK
        bat = v.battery
        return M.MAVLink_sys_status_message(
            present, present, health, 200, int(bat.voltage_v * 1000), int(bat.current_a * 100),
            int(bat.remaining * 100), 0, 0, 0, 0, 0, 0)

    def system_time(self) -> Message:
        """PX4's SYSTEM_TIME: the realtime clock (GPS-set on a board, the host's in SITL),
        here the wall clock plus the ``clock_skew`` fault."""
        return M.MAVLink_system_time_message(int((time.time() + self.v.gps_skew_s) * 1e6), self._ms())

    def timesync_request(self) -> Message:
        return M.MAVLink_timesync_message(0, int(self.v.reported_boot_s() * 1e9))

    def gps_raw_int(self) -> Message:
        v = self.v
        if not v.gps_ok:  # a receiver without a fix: no position, unknown accuracy, no satellites
            return M.MAVLink_gps_raw_int_message(self._us(), M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, _UINT16_MAX,
                                                 _UINT16_MAX, _UINT16_MAX, _UINT16_MAX, 0)
        lat, lon, alt = v.global_position()
        vel = v.reported_vel_ned_mps()
        cog = (math.degrees(math.atan2(vel[1], vel[0])) % 360.0) * 100
        return M.MAVLink_gps_raw_int_message(
            self._us(), M.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 80, 120,
            int(math.hypot(vel[0], vel[1]) * 100), int(cog), 12)

    def attitude(self) -> Message:
        roll, pitch, yaw = self._attitude()
        return M.MAVLink_attitude_message(self._ms(), roll, pitch, yaw, 0.0, 0.0, self.v.body.yaw_rate_rad_s)

    def attitude_quaternion(self) -> Message:
        q = quaternion(*self._attitude())
        return M.MAVLink_attitude_quaternion_message(self._ms(), *q, 0.0, 0.0, self.v.body.yaw_rate_rad_s)

    def local_position_ned(self) -> Message:
        pos, vel = self.v.reported_pos_ned_m(), self.v.reported_vel_ned_mps()
        return M.MAVLink_local_position_ned_message(self._ms(), *pos, *vel)

    def global_position_int(self) -> Message | None:
        """None while the estimator has no valid global position (EKF2 then publishes none)."""
        v = self.v
        if not v.position_valid():
            return None
        lat, lon, alt = v.global_position()
        vel = v.reported_vel_ned_mps()
        hdg = int((math.degrees(v.body.yaw_rad) % 360.0) * 100) % 36000
        return M.MAVLink_global_position_int_message(
            self._ms(), int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
            int(v.relative_alt_m() * 1000), *(max(-32768, min(32767, int(x * 100))) for x in vel), hdg)

    def position_target_local_ned(self) -> Message | None:
        v = self.v
        if not v.armed or v.active_setpoint is None:
            return None
        sp, ctl = v.active_setpoint, v.controller
        pos, vel, acc = sp.pos_ned_m, ctl.vel_sp_mps, ctl.acc_sp_mps2
        mask = _nan_mask(pos + vel + acc + (sp.yaw_rad, sp.yaw_rate_rad_s),
                         (1, 2, 4, 8, 16, 32, 64, 128, 256, 1024, 2048))
        return M.MAVLink_position_target_local_ned_message(
            self._ms(), M.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, sp.yaw_rad, sp.yaw_rate_rad_s)

    def vfr_hud(self) -> Message:
        v = self.v
        vel = v.body.vel_ned_mps
        speed = math.hypot(vel[0], vel[1])
        heading = int(math.degrees(v.body.yaw_rad) % 360.0)
        throttle = int(50 * v.thrust_ratio())
        return M.MAVLink_vfr_hud_message(speed, speed, heading, throttle, v.global_position()[2], -vel[2])

    def odometry(self) -> Message:
        v = self.v
        roll, pitch, yaw = self._attitude()
        pos, vel = v.reported_pos_ned_m(), v.reported_vel_ned_mps()
        c, s = math.cos(yaw), math.sin(yaw)
        vel_body = (c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1], vel[2])
        return M.MAVLink_odometry_message(
            self._us(), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *pos, quaternion(roll, pitch, yaw),
            *vel_body, 0.0, 0.0, v.body.yaw_rate_rad_s, _NAN_COV, _NAN_COV, 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT)

    def altitude(self) -> Message:
        v = self.v
        amsl = v.global_position()[2]
        agl = v.body.ground_d_m - v.body.pos_ned_m[2]
        return M.MAVLink_altitude_message(self._us(), amsl, amsl, -v.body.pos_ned_m[2], v.relative_alt_m(),
                                          _NAN, agl)

    def home_position(self) -> Message:
        v = self.v
        lat, lon, alt = v.home_global()
        n, e, d = v.home_ned_m
        return M.MAVLink_home_position_message(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), n, e, d,
                                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._us())

    def extended_sys_state(self) -> Message:
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, self.v.landed_state())

    def battery_status(self) -> Message:
        v = self.v
        bat = v.battery
        cell_mv = int(bat.voltage_v / bat.cells * 1000)
        cells = [cell_mv] * bat.cells + [_UINT16_MAX] * (10 - bat.cells)
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells, int(bat.current_a * 100),
            int(bat.consumed_mah), -1, int(bat.remaining * 100), 0, _CHARGE_STATE[v.battery_warning])

    def autopilot_version(self) -> Message:
        zeros8 = [0] * 8
        return M.MAVLink_autopilot_version_message(
            _CAPABILITIES, PX4_VERSION, PX4_VERSION, 0, 0, zeros8, zeros8, zeros8, 0, 0, 0x4558_0000 + self.v.sysid)

    def flight_information(self) -> Message:
        """PX4's FLIGHT_INFORMATION stream: UTC arming/takeoff times (0 until they happen) and
        the flight UUID, which PX4 counts up on every arming (COM_FLIGHT_UUID)."""
        v = self.v
        return M.MAVLink_flight_information_message(self._ms(), v.armed_utc_us, v.takeoff_utc_us, v.flight_uuid)
