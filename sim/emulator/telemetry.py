"""Vehicle state -> the MAVLink messages PX4 streams (encoding only, no timing).

Field choices follow PX4's src/modules/mavlink/streams/*.hpp: SYS_STATUS sets
the sensor bits MAVSDK's health checks look for, ODOMETRY carries body-frame
velocity, GLOBAL_POSITION_INT altitude is AMSL with relative_alt above home.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Callable

from pymavlink.dialects.v20 import common as mavlink2

from .dynamics import attitude_rad, quaternion
from .modes import heartbeat_base_mode

if TYPE_CHECKING:
    from .vehicle import Vehicle

M = mavlink2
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
_NAN = float("nan")
_NAN_COV = [_NAN] + [0.0] * 20
_UINT16_MAX = 65535


def _nan_mask(values: tuple[float, ...], bits: tuple[int, ...]) -> int:
    return sum(b for v, b in zip(values, bits) if v != v)


class Telemetry:
    """Builds one vehicle's messages on demand; `build(msg_id)` is what links stream."""

    def __init__(self, vehicle: "Vehicle") -> None:
        self.v = vehicle
        self.mav = mavlink2.MAVLink(None, vehicle.sysid, 1)
        self._builders: dict[int, Callable[[], "mavlink2.MAVLink_message | None"]] = {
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
        }

    def can_build(self, msg_id: int) -> bool:
        return msg_id in self._builders

    def build(self, msg_id: int) -> "mavlink2.MAVLink_message | None":
        builder = self._builders.get(msg_id)
        return builder() if builder else None

    # ---- helpers -----------------------------------------------------------
    def _ms(self) -> int:
        return int(self.v.time_s * 1000) & 0xFFFFFFFF

    def _us(self) -> int:
        return int(self.v.time_s * 1e6)

    def _attitude(self) -> tuple[float, float, float]:
        b = self.v.body
        return attitude_rad(b.acc_ned_m_s2, b.yaw_rad)

    # ---- messages ------------------------------------------------------------
    def heartbeat(self) -> "mavlink2.MAVLink_message":
        v = self.v
        if v.armed:
            status = M.MAV_STATE_CRITICAL if v.failsafe else M.MAV_STATE_ACTIVE
        else:
            status = M.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, heartbeat_base_mode(v.mode, v.armed),
            v.mode.custom_mode, status, 3)

    def sys_status(self) -> "mavlink2.MAVLink_message":
        v = self.v
        health = _SENSORS | (M.MAV_SYS_STATUS_PREARM_CHECK if v.arming_check() is None else 0)
        present = _SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK
        bat = v.battery
        return self.mav.sys_status_encode(
            present, present, health, 200, int(bat.voltage_v * 1000), int(bat.current_a * 100),
            int(bat.remaining * 100), 0, 0, 0, 0, 0, 0)

    def system_time(self) -> "mavlink2.MAVLink_message":
        return self.mav.system_time_encode(int(time.time() * 1e6), self._ms())

    def timesync_request(self) -> "mavlink2.MAVLink_message":
        return self.mav.timesync_encode(0, int(self.v.time_s * 1e9))

    def gps_raw_int(self) -> "mavlink2.MAVLink_message":
        lat, lon, alt = self.v.global_position()
        vel = self.v.reported_vel_ned_m_s()
        cog = (math.degrees(math.atan2(vel[1], vel[0])) % 360.0) * 100
        return self.mav.gps_raw_int_encode(
            self._us(), 3, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 80, 120,
            int(math.hypot(vel[0], vel[1]) * 100), int(cog), 12)

    def attitude(self) -> "mavlink2.MAVLink_message":
        roll, pitch, yaw = self._attitude()
        return self.mav.attitude_encode(self._ms(), roll, pitch, yaw, 0.0, 0.0, self.v.body.yaw_rate_rad_s)

    def attitude_quaternion(self) -> "mavlink2.MAVLink_message":
        q = quaternion(*self._attitude())
        return self.mav.attitude_quaternion_encode(self._ms(), *q, 0.0, 0.0, self.v.body.yaw_rate_rad_s)

    def local_position_ned(self) -> "mavlink2.MAVLink_message":
        pos, vel = self.v.reported_pos_ned_m(), self.v.reported_vel_ned_m_s()
        return self.mav.local_position_ned_encode(self._ms(), *pos, *vel)

    def global_position_int(self) -> "mavlink2.MAVLink_message":
        v = self.v
        lat, lon, alt = v.global_position()
        vel = v.reported_vel_ned_m_s()
        hdg = int((math.degrees(v.body.yaw_rad) % 360.0) * 100) % 36000
        return self.mav.global_position_int_encode(
            self._ms(), int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
            int(v.relative_alt_m() * 1000), *(max(-32768, min(32767, int(x * 100))) for x in vel), hdg)

    def position_target_local_ned(self) -> "mavlink2.MAVLink_message | None":
        v = self.v
        if not v.armed or v.active_setpoint is None:
            return None
        sp, ctl = v.active_setpoint, v.controller
        pos, vel, acc = sp.pos_ned_m, ctl.vel_sp_m_s, ctl.acc_sp_m_s2
        mask = _nan_mask(pos + vel + acc + (sp.yaw_rad, sp.yaw_rate_rad_s),
                         (1, 2, 4, 8, 16, 32, 64, 128, 256, 1024, 2048))
        return self.mav.position_target_local_ned_encode(
            self._ms(), M.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, sp.yaw_rad, sp.yaw_rate_rad_s)

    def vfr_hud(self) -> "mavlink2.MAVLink_message":
        v = self.v
        vel = v.body.vel_ned_m_s
        speed = math.hypot(vel[0], vel[1])
        heading = int(math.degrees(v.body.yaw_rad) % 360.0)
        throttle = int(50 * v.thrust_ratio())
        return self.mav.vfr_hud_encode(speed, speed, heading, throttle, v.global_position()[2], -vel[2])

    def odometry(self) -> "mavlink2.MAVLink_message":
        v = self.v
        roll, pitch, yaw = self._attitude()
        pos, vel = v.reported_pos_ned_m(), v.reported_vel_ned_m_s()
        c, s = math.cos(yaw), math.sin(yaw)
        vel_body = (c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1], vel[2])
        return self.mav.odometry_encode(
            self._us(), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *pos, quaternion(roll, pitch, yaw),
            *vel_body, 0.0, 0.0, v.body.yaw_rate_rad_s, _NAN_COV, _NAN_COV, 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT)

    def altitude(self) -> "mavlink2.MAVLink_message":
        v = self.v
        amsl = v.global_position()[2]
        agl = v.body.ground_d_m - v.body.pos_ned_m[2]
        return self.mav.altitude_encode(self._us(), amsl, amsl, -v.body.pos_ned_m[2], v.relative_alt_m(),
                                         _NAN, agl)

    def home_position(self) -> "mavlink2.MAVLink_message":
        v = self.v
        lat, lon, alt = v.home_global()
        n, e, d = v.home_ned_m
        return self.mav.home_position_encode(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), n, e, d,
                                              [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._us())

    def extended_sys_state(self) -> "mavlink2.MAVLink_message":
        return self.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, self.v.landed_state())

    def battery_status(self) -> "mavlink2.MAVLink_message":
        bat = self.v.battery
        cell_mv = int(bat.voltage_v / bat.cells * 1000)
        cells = [cell_mv] * bat.cells + [_UINT16_MAX] * (10 - bat.cells)
        return self.mav.battery_status_encode(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells, int(bat.current_a * 100),
            int(bat.consumed_mah), -1, int(bat.remaining * 100), 0, M.MAV_BATTERY_CHARGE_STATE_OK)

    def autopilot_version(self) -> "mavlink2.MAVLink_message":
        zeros8 = [0] * 8
        return self.mav.autopilot_version_encode(
            _CAPABILITIES, PX4_VERSION, PX4_VERSION, 0, 0, zeros8, zeros8, zeros8, 0, 0, 0x4558_0000 + self.v.sysid)
