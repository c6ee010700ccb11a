"""One emulated PX4 vehicle: Commander-like state machine plus MAVLink handlers.

The rules follow PX4's Commander / UserModeIntention / Failsafe and
mavlink_receiver.cpp (see README.md for the source references and where the
emulator simplifies).  Physics is delegated to dynamics.py, autonomous modes
to navigator.py, wire encoding to telemetry.py, and transport to link.py.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

from pymavlink.dialects.v20 import common as mavlink2

from companion.structs import Vec3

from . import dynamics
from .battery import Battery
from .disturbances import NoiseConfig, SensorNoise, Wind, WindConfig
from .dynamics import NAN, Body, Controller, Limits, Setpoint
from .geo import PX4_SITL_HOME, GeoPoint, LocalProjection
from .link import NORMAL_RATES_HZ, ONBOARD_RATES_HZ, Addr, Link
from .modes import FlightMode, ModeRequest, decode_custom_mode, parse_set_mode
from .navigator import Navigator
from .params import ParamType, Params, decode_wire_value, encode_wire_value
from .telemetry import Telemetry

M = mavlink2
ACCEPTED = M.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = M.MAV_RESULT_DENIED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FAILED = M.MAV_RESULT_FAILED

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: skip checks
LAND_DETECT_S = 0.5  # time on the ground before "landed" (PX4's land detector hysteresis, in outline)
BATTERY_ARM_MIN = 0.07

_POS_BITS = (1, 2, 4)
_VEL_BITS = (8, 16, 32)
_ACC_BITS = (64, 128, 256)
_FORCE_BIT = 512
_YAW_BIT = 1024
_YAW_RATE_BIT = 2048


@dataclass(frozen=True)
class VehicleConfig:
    """Where one vehicle lives and how it is wired.  instance is PX4's -i."""

    instance: int
    api_bind_port: int
    api_remote: Addr
    gcs_bind_port: int | None = None
    gcs_remote: Addr = ("127.0.0.1", 14550)
    bind_host: str = "127.0.0.1"
    start_ned_m: Vec3 = (0.0, 0.0, 0.0)  # in the shared world frame around world_origin
    world_origin: GeoPoint = PX4_SITL_HOME
    params: Mapping[str, float] = field(default_factory=dict)
    wind: WindConfig | None = None
    noise: NoiseConfig | None = None
    seed: int = 0

    @property
    def sysid(self) -> int:
        return self.instance + 1


def _masked(values: tuple[float, float, float], mask: int, bits: tuple[int, int, int]) -> Vec3:
    return tuple(NAN if mask & b else float(x) for x, b in zip(values, bits))  # type: ignore[return-value]


def _any_finite(v: Vec3) -> bool:
    return any(x == x for x in v)


class Vehicle:
    """Commander, navigator glue and MAVLink handlers of one PX4 instance."""

    def __init__(self, config: VehicleConfig, clock: Callable[[], float], log: logging.Logger | None = None) -> None:
        self.config = config
        self.sysid = config.sysid
        self.log = log or logging.getLogger(f"sim.emulator.vehicle{config.instance}")
        self._clock = clock
        self.time_s = clock()
        overrides = {"MAV_SYS_ID": float(self.sysid), **config.params}
        self.params = Params(overrides)
        self.limits = Limits.from_params(self.params)

        start = config.start_ned_m
        world = LocalProjection(config.world_origin)
        lat, lon = world.to_global(start[0], start[1])
        self.origin = GeoPoint(lat, lon, config.world_origin.alt_m - start[2])  # EKF origin = own start
        self._proj = LocalProjection(self.origin)
        self.body = Body()
        self.controller = Controller()
        self.navigator = Navigator()
        self.battery = Battery()
        self._air = Wind(config.wind or WindConfig(), config.seed)
        self._noise = SensorNoise(config.noise, config.seed) if config.noise else None
        self._noisy: tuple[list[float], list[float]] | None = None

        self.armed = False
        self.mode = FlightMode.AUTO_LOITER
        self.user_mode = FlightMode.AUTO_LOITER
        self._mode_after_disarm = FlightMode.AUTO_LOITER
        self.failsafe = False
        self._failsafe_action: FlightMode | str | None = None
        self._failsafe_action_at_s = 0.0
        self.home_ned_m: Vec3 = (0.0, 0.0, 0.0)
        self.active_setpoint: Setpoint | None = None
        self._offboard_sp: Setpoint | None = None
        self._offboard_sp_time_s = -math.inf
        self._armed_at_s = 0.0
        self._have_taken_off = False
        self._ground_time_s = LAND_DETECT_S
        self._landed_at_s = self.time_s
        self.landed = True
        self._takeoff_d_m: float | None = None
        self._text_next_s: dict[str, float] = {}

        self.telemetry = Telemetry(self)
        self.links: list[Link] = []
        self.api_link = Link(f"vehicle{config.instance}/api", self.sysid, 1, config.api_remote,
                             ONBOARD_RATES_HZ, self.handle, self.log)
        self.links.append(self.api_link)
        self.gcs_link: Link | None = None
        if config.gcs_bind_port is not None:
            self.gcs_link = Link(f"vehicle{config.instance}/gcs", self.sysid, 1, config.gcs_remote,
                                 NORMAL_RATES_HZ, self.handle, self.log)
            self.links.append(self.gcs_link)

    # ---- lifecycle ---------------------------------------------------------
    async def open(self) -> None:
        cfg = self.config
        await self.api_link.open(cfg.bind_host, cfg.api_bind_port)
        if self.gcs_link is not None and cfg.gcs_bind_port is not None:
            await self.gcs_link.open(cfg.bind_host, cfg.gcs_bind_port)

    def close(self) -> None:
        for link in self.links:
            link.close()

    # ---- state views -------------------------------------------------------
    @property
    def world_pos_ned_m(self) -> Vec3:
        """True position in the shared world frame (start offset + local position)."""
        s, p = self.config.start_ned_m, self.body.pos_ned_m
        return (s[0] + p[0], s[1] + p[1], s[2] + p[2])

    def offboard_signal_ok(self) -> bool:
        return self.time_s - self._offboard_sp_time_s <= self.params["COM_OF_LOSS_T"]

    def arming_check(self) -> str | None:
        """Why arming would be refused in the current mode, None if it would not."""
        if self.user_mode.prevents_arming:
            return f"Arming denied: not possible in {self.user_mode.name}"
        if self.user_mode is FlightMode.OFFBOARD and not self.offboard_signal_ok():
            return "Arming denied: no offboard signal"
        if not self._mode_can_run(self.user_mode):
            return "Arming denied: no manual control input"
        if self.battery.remaining < BATTERY_ARM_MIN:
            return "Arming denied: battery critically low"
        return None

    def landed_state(self) -> int:
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.mode is FlightMode.AUTO_TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.mode is FlightMode.AUTO_LAND:
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def thrust_ratio(self) -> float:
        """Thrust relative to hover, for battery drain and VFR_HUD."""
        if not self.armed:
            return 0.0
        return max(0.0, 1.0 - self.body.acc_ned_m_s2[2] / dynamics.GRAVITY_M_S2)

    def global_position(self) -> tuple[float, float, float]:
        pos = self.reported_pos_ned_m()
        lat, lon = self._proj.to_global(pos[0], pos[1])
        return lat, lon, self.origin.alt_m - pos[2]

    def home_global(self) -> tuple[float, float, float]:
        lat, lon = self._proj.to_global(self.home_ned_m[0], self.home_ned_m[1])
        return lat, lon, self.origin.alt_m - self.home_ned_m[2]

    def relative_alt_m(self) -> float:
        return self.home_ned_m[2] - self.reported_pos_ned_m()[2]

    def reported_pos_ned_m(self) -> list[float]:
        return self._noisy[0] if self._noisy else self.body.pos_ned_m

    def reported_vel_ned_m_s(self) -> list[float]:
        return self._noisy[1] if self._noisy else self.body.vel_ned_m_s

    # ---- the fixed-rate step -------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Commander checks, then one physics step.  Called at the physics rate."""
        self.time_s = self._clock()
        self._check_offboard_signal()
        sp = self._current_setpoint() if self.armed else None
        self.active_setpoint = sp
        ext = (0.0, 0.0, 0.0) if self.body.on_ground else self._air.acceleration(self.body.vel_ned_m_s, dt_s)
        dynamics.step(self.body, self.controller, sp, self.limits, dt_s,
                      smooth=self.mode is not FlightMode.OFFBOARD, ext_acc_m_s2=ext)
        self.battery.drain(self.thrust_ratio(), dt_s)
        if self._noise is not None and self._noise.enabled:
            self._noisy = self._noise.perturb(self.body.pos_ned_m, self.body.vel_ned_m_s)
        self._update_land_detector(dt_s)
        self._update_navigation()

    def service_links(self, now_s: float) -> None:
        self.time_s = now_s
        for link in self.links:
            link.service(now_s, self.telemetry.build)

    def _current_setpoint(self) -> Setpoint:
        if self.mode is FlightMode.OFFBOARD and self._offboard_sp is not None:
            return self._offboard_sp
        return self.navigator.setpoint(self.mode, self.body, self.params, self.home_ned_m)

    def _update_land_detector(self, dt_s: float) -> None:
        if self.body.on_ground:
            self._ground_time_s += dt_s
        else:
            self._ground_time_s = 0.0
        landed = self._ground_time_s >= LAND_DETECT_S
        if landed != self.landed:
            self.landed = landed
            self._landed_at_s = self.time_s
            if not landed and self.armed:
                self._have_taken_off = True
        if not self.armed or not self.landed:
            return
        since_landed = self.time_s - self._landed_at_s
        since_armed = self.time_s - self._armed_at_s
        land_t, prflt_t = self.params["COM_DISARM_LAND"], self.params["COM_DISARM_PRFLT"]
        if self._have_taken_off and land_t > 0 and since_landed >= land_t:
            self._disarm("Disarmed by landing")
        elif not self._have_taken_off and prflt_t > 0 and since_armed >= prflt_t:
            self._disarm("Disarmed by auto preflight disarming")

    def _update_navigation(self) -> None:
        if self.armed and self.mode is FlightMode.AUTO_TAKEOFF and self.navigator.takeoff_done(self.body, self.params):
            # PX4's navigator switches to Loiter itself once the takeoff altitude is reached.
            self.user_mode = self._mode_after_disarm = FlightMode.AUTO_LOITER
            self._set_nav(FlightMode.AUTO_LOITER)
            self.navigator.hold_at_takeoff_altitude()

    # ---- commander ---------------------------------------------------------------
    def _mode_can_run(self, mode: FlightMode) -> bool:
        if mode.needs_manual_control or mode is FlightMode.AUTO_MISSION:
            return False  # no RC and no mission in the emulator
        if mode is FlightMode.OFFBOARD:
            return self.offboard_signal_ok()
        return True

    def _set_nav(self, mode: FlightMode, relatch: bool = False) -> None:
        if relatch or mode is not self.mode:
            self.navigator.enter(mode, self.body, self.params, self.home_ned_m, self._takeoff_d_m)
        self.mode = mode

    def _change_user_mode(self, mode: FlightMode, force: bool = False) -> bool:
        """UserModeIntention::change: always allowed while disarmed; armed only if the mode can run."""
        if self.armed and not force and not self._mode_can_run(mode):
            return False
        self.user_mode = mode
        if not mode.prevents_arming:
            self._mode_after_disarm = mode
        self._clear_failsafe()
        self._set_nav(mode, relatch=mode is FlightMode.AUTO_TAKEOFF)
        return True

    def _arm(self, force: bool) -> int:
        if self.armed:
            return ACCEPTED
        reason = None if force else self.arming_check()
        if reason:
            self.statustext(M.MAV_SEVERITY_CRITICAL, reason)
            return TEMPORARILY_REJECTED
        self.armed = True
        self._armed_at_s = self.time_s
        self._have_taken_off = not self.landed
        self.home_ned_m = (self.body.pos_ned_m[0], self.body.pos_ned_m[1], self.body.pos_ned_m[2])
        self.controller.reset()
        self._set_nav(self.user_mode, relatch=True)
        self.statustext(M.MAV_SEVERITY_INFO, "Armed by external command")
        return ACCEPTED

    def _disarm(self, reason: str, force: bool = False) -> int:
        if not self.armed:
            return ACCEPTED
        if not force and not self.landed:
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self.armed = False
        self._clear_failsafe()
        if self.user_mode.prevents_arming or self.mode.prevents_arming:
            self.user_mode = self._mode_after_disarm
            self._set_nav(self.user_mode)
        self.statustext(M.MAV_SEVERITY_INFO, reason)
        return ACCEPTED

    def _clear_failsafe(self) -> None:
        self.failsafe = False
        self._failsafe_action = None

    def _check_offboard_signal(self) -> None:
        """Failsafe::checkModeFallback for the offboard signal (COM_OF_LOSS_T, COM_OBL_RC_ACT)."""
        if not self.armed or self.user_mode is not FlightMode.OFFBOARD:
            return
        if self.offboard_signal_ok():
            if self.failsafe:  # mode fallbacks clear when the condition clears
                self._clear_failsafe()
                self._set_nav(FlightMode.OFFBOARD)
                self.statustext(M.MAV_SEVERITY_INFO, "Failsafe cleared: offboard signal regained")
            return
        if not self.failsafe:
            self.failsafe = True
            action = self._offboard_loss_action()
            delay_s = self.params["COM_FAIL_ACT_T"]
            if action in (FlightMode.AUTO_LOITER, "disarm") or delay_s <= 0:
                self._failsafe_action, self._failsafe_action_at_s = action, self.time_s
            else:  # PX4 holds first so the user can take over, then acts
                self._failsafe_action, self._failsafe_action_at_s = action, self.time_s + delay_s
                self._set_nav(FlightMode.AUTO_LOITER)
            name = action if isinstance(action, str) else action.name
            self.statustext(M.MAV_SEVERITY_CRITICAL, f"Failsafe activated: no offboard signal, {name}")
        if self._failsafe_action is not None and self.time_s >= self._failsafe_action_at_s:
            action, self._failsafe_action = self._failsafe_action, None
            if action == "disarm":
                self._disarm("Disarmed by failsafe", force=True)
            elif action == "terminate":
                self._disarm("Flight termination active", force=True)
            elif isinstance(action, FlightMode):
                self._set_nav(action)

    def _offboard_loss_action(self) -> FlightMode | str:
        """COM_OBL_RC_ACT; Position/Altitude/Stabilized need RC, so PX4's chain ends in Return."""
        return {
            3: FlightMode.AUTO_RTL, 4: FlightMode.AUTO_LAND, 5: FlightMode.AUTO_LOITER,
            6: "terminate", 7: "disarm",
        }.get(int(self.params["COM_OBL_RC_ACT"]), FlightMode.AUTO_RTL)

    # ---- MAVLink input -------------------------------------------------------------
    def handle(self, msg: "mavlink2.MAVLink_message", link: Link, addr: Addr) -> None:
        self.time_s = self._clock()
        msg_id = msg.get_msgId()
        if msg_id in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            self._handle_command(msg, link, addr)
        elif msg_id == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            self._accept_setpoint(self._setpoint_from_local(msg), msg)
        elif msg_id == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            self._accept_setpoint(self._setpoint_from_global(msg), msg)
        elif msg_id == M.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                link.send(self.telemetry.mav.timesync_encode(int(self.time_s * 1e9), msg.ts1), also_to=addr)
        elif msg_id == M.MAVLINK_MSG_ID_SET_MODE:
            result = self._set_mode(msg.base_mode, *decode_custom_mode(msg.custom_mode))
            self._ack(link, addr, msg, M.MAV_CMD_DO_SET_MODE, result)
        elif msg_id in (M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, M.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
                        M.MAVLINK_MSG_ID_PARAM_SET):
            self._handle_param(msg, link, addr)

    def _ack(self, link: Link, addr: Addr, msg: "mavlink2.MAVLink_message", command: int, result: int) -> None:
        link.send(self.telemetry.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), also_to=addr)

    def _handle_command(self, msg: "mavlink2.MAVLink_message", link: Link, addr: Addr) -> None:
        if msg.target_component not in (0, 1):
            self._ack(link, addr, msg, msg.command, FAILED)  # PX4: command for a component it does not know
            return
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT
        p = (msg.param1, msg.param2, msg.param3, msg.param4,
             msg.x / 1e7 if is_int else msg.param5, msg.y / 1e7 if is_int else msg.param6,
             msg.z if is_int else msg.param7)
        cmd = msg.command
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = math.isfinite(p[1]) and int(round(p[1])) == FORCE_MAGIC
            if p[0] == 1.0:
                result = self._arm(force)
            elif p[0] == 0.0:
                result = self._disarm("Disarmed by external command", force)
            else:
                result = DENIED
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            result = self._set_mode(int(p[0]), int(p[1]), int(p[2]))
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            # param7 is the AMSL takeoff altitude; NaN means MIS_TAKEOFF_ALT above home.
            self._takeoff_d_m = self.origin.alt_m - p[6] if math.isfinite(p[6]) else None
            ok = self._change_user_mode(FlightMode.AUTO_TAKEOFF)
            if ok and self.armed and not self.landed and self.navigator.takeoff_done(self.body, self.params):
                self.statustext(M.MAV_SEVERITY_INFO, "Already higher than takeoff altitude")
            result = ACCEPTED if ok else TEMPORARILY_REJECTED
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = ACCEPTED if self._change_user_mode(FlightMode.AUTO_LAND, force=True) else TEMPORARILY_REJECTED
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = ACCEPTED if self._change_user_mode(FlightMode.AUTO_RTL) else TEMPORARILY_REJECTED
        elif cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            result = ACCEPTED
            if p[0] > 0.5:
                self._disarm("Flight termination active", force=True)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(p[0] + 0.5)
            if self.telemetry.can_build(msg_id) and msg_id != M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                link.set_message_interval(msg_id, p[1], self.time_s)
                result = ACCEPTED
            else:
                result = FAILED
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0] + 0.5)
            link.send(self.telemetry.mav.message_interval_encode(msg_id, link.message_interval_us(msg_id)),
                      also_to=addr)
            result = ACCEPTED
        elif cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                     M.MAV_CMD_GET_HOME_POSITION):
            wanted = {M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                      M.MAV_CMD_GET_HOME_POSITION: M.MAVLINK_MSG_ID_HOME_POSITION}.get(cmd, int(p[0] + 0.5))
            reply = self.telemetry.build(wanted)
            if reply is not None:
                link.send(reply, also_to=addr)
            result = ACCEPTED if reply is not None else DENIED
        else:
            result = UNSUPPORTED
        self._ack(link, addr, msg, cmd, result)

    def _set_mode(self, base_mode: int, main_mode: int, sub_mode: int) -> int:
        kind, mode = parse_set_mode(base_mode, main_mode, sub_mode)
        if kind is ModeRequest.UNSUPPORTED_AUTO:
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Unsupported auto mode")
            return TEMPORARILY_REJECTED
        if mode is None:
            return ACCEPTED
        force = mode is FlightMode.AUTO_LAND
        return ACCEPTED if self._change_user_mode(mode, force=force) else TEMPORARILY_REJECTED

    # ---- offboard setpoints (mavlink_receiver.cpp) -----------------------------------
    def _setpoint_from_local(self, m: "mavlink2.MAVLink_message") -> Setpoint | str | None:
        if m.target_component not in (0, 1):
            return None
        mask = m.type_mask
        if m.coordinate_frame == M.MAV_FRAME_LOCAL_NED:
            pos = _masked((m.x, m.y, m.z), mask, _POS_BITS)
            vel = _masked((m.vx, m.vy, m.vz), mask, _VEL_BITS)
            acc = _masked((m.afx, m.afy, m.afz), mask, _ACC_BITS)
        elif m.coordinate_frame == M.MAV_FRAME_BODY_NED:
            # PX4 rotates body velocity by yaw and acceleration by the attitude; position is not supported.
            c, s = math.cos(self.body.yaw_rad), math.sin(self.body.yaw_rad)
            pos = (NAN, NAN, NAN)
            vel = acc = (NAN, NAN, NAN)
            if not mask & (8 | 16 | 32):
                vel = (c * m.vx - s * m.vy, s * m.vx + c * m.vy, float(m.vz))
            if not mask & (64 | 128 | 256):
                acc = (c * m.afx - s * m.afy, s * m.afx + c * m.afy, float(m.afz))
        else:
            return f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {m.coordinate_frame} unsupported"
        return self._finish_setpoint(pos, vel, acc, mask, m.yaw, m.yaw_rate, "SET_POSITION_TARGET_LOCAL_NED")

    def _setpoint_from_global(self, m: "mavlink2.MAVLink_message") -> Setpoint | str | None:
        if m.target_component not in (0, 1):
            return None
        mask = m.type_mask
        frame = m.coordinate_frame
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            alt_amsl = m.alt
        elif frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt_amsl = m.alt + self.home_global()[2]
        else:
            return f"SET_POSITION_TARGET_GLOBAL_INT coordinate frame {frame} unsupported"
        north, east = self._proj.to_local(m.lat_int / 1e7, m.lon_int / 1e7)
        pos = _masked((north, east, self.origin.alt_m - alt_amsl), mask, _POS_BITS)
        vel = _masked((m.vx, m.vy, m.vz), mask, _VEL_BITS)
        acc = _masked((m.afx, m.afy, m.afz), mask, _ACC_BITS)
        return self._finish_setpoint(pos, vel, acc, mask, m.yaw, m.yaw_rate, "SET_POSITION_TARGET_GLOBAL_INT")

    @staticmethod
    def _finish_setpoint(pos: Vec3, vel: Vec3, acc: Vec3, mask: int, yaw: float, yaw_rate: float,
                         name: str) -> Setpoint | str:
        if _any_finite(acc) and mask & _FORCE_BIT:
            return f"{name} force not supported"
        if not (_any_finite(pos) or _any_finite(vel) or _any_finite(acc)):
            return f"{name} invalid"
        return Setpoint(pos, vel, acc, NAN if mask & _YAW_BIT else float(yaw),
                        NAN if mask & _YAW_RATE_BIT else float(yaw_rate))

    def _accept_setpoint(self, sp: Setpoint | str | None, msg: "mavlink2.MAVLink_message") -> None:
        """Any valid setpoint is offboard proof of life; it is tracked only in OFFBOARD."""
        if isinstance(sp, str):
            self.statustext(M.MAV_SEVERITY_CRITICAL, sp, rate_limit_key=sp)
            return
        if sp is None:
            return
        self._offboard_sp = sp
        self._offboard_sp_time_s = self.time_s

    # ---- parameters --------------------------------------------------------------------
    def _param_value(self, name: str) -> "mavlink2.MAVLink_message":
        spec = self.params.spec(name)
        return self.telemetry.mav.param_value_encode(
            name.encode(), encode_wire_value(self.params[name], spec.type), spec.type, len(self.params),
            self.params.index(name))

    def _handle_param(self, msg: "mavlink2.MAVLink_message", link: Link, addr: Addr) -> None:
        if msg.target_component not in (0, 1):
            return
        msg_id = msg.get_msgId()
        if msg_id == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for name in self.params:
                link.send(self._param_value(name), also_to=addr)
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if msg_id == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ and msg.param_index >= 0:
            name = self.params.name_at(msg.param_index) or ""
        if name not in self.params:
            self.statustext(M.MAV_SEVERITY_ERROR, f"[pm] unknown param: {name[:16]}", rate_limit_key="pm")
            return
        if msg_id == M.MAVLINK_MSG_ID_PARAM_SET:
            spec = self.params.spec(name)
            wire_type = ParamType.INT32 if msg.param_type == ParamType.INT32 else ParamType.REAL32
            value = decode_wire_value(msg.param_value, wire_type)
            if spec.type is ParamType.INT32 and wire_type is ParamType.REAL32 and not math.isfinite(value):
                return
            self.params.set(name, value)
            self.limits = Limits.from_params(self.params)
        link.send(self._param_value(name), also_to=addr)

    # ---- status text -----------------------------------------------------------------------
    def statustext(self, severity: int, text: str, rate_limit_key: str | None = None) -> None:
        """STATUSTEXT on every link; repeated complaints about bad input at most once a second."""
        if rate_limit_key is not None:
            if self.time_s < self._text_next_s.get(rate_limit_key, -math.inf):
                return
            self._text_next_s[rate_limit_key] = self.time_s + 1.0
        self.log.info("vehicle%d: %s", self.config.instance, text)
        msg = self.telemetry.mav.statustext_encode(severity, text.encode()[:50])
        for link in self.links:
            link.send(msg)

