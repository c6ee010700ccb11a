"""One emulated PX4 vehicle: Commander-like state machine plus MAVLink handlers.

The rules follow PX4's Commander / UserModeIntention / Failsafe and
mavlink_receiver.cpp (see README.md for the source references and where the
emulator simplifies).  Physics is delegated to dynamics.py, autonomous modes
to navigator.py, failsafe decisions to failsafe.py, message building to
telemetry.py, services.py and mission.py, and transport to link.py.  Faults are injected
through ``vehicle.faults`` (faults.py), applied here on the vehicle's own clock.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from companion.structs import Vec3

from . import dynamics, services, telemetry
from .battery import Battery
from .commands import bad_params
from .disturbances import NoiseConfig, SensorNoise, Wind, WindConfig
from .dynamics import Body, Controller, Limits, Setpoint
from .failsafe import (
    BATTERY_WARNING_CRITICAL,
    BATTERY_WARNING_NONE,
    DISARM,
    TERMINATE,
    Action,
    battery_level_name,
    battery_warning,
    low_battery_action,
    offboard_loss_action,
)
from .faults import Faults
from .forwarding import forwarded
from .geo import PX4_SITL_HOME, GeoPoint, LocalProjection
from .link import NORMAL_RATES_HZ, ONBOARD_RATES_HZ, Addr, Link
from .mission import MissionManager, MissionStore
from .modes import FlightMode, ModeRequest, decode_custom_mode, parse_set_mode
from .navigator import Navigator
from .offboard import setpoint_from_global, setpoint_from_local
from .params import Params, decode_wire_value
from .telemetry import Telemetry

__all__ = ["REBOOT_DELAY_S", "REBOOT_SILENCE_S", "Vehicle", "VehicleConfig"]

M = mavlink2
ACCEPTED = M.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = M.MAV_RESULT_DENIED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FAILED = M.MAV_RESULT_FAILED

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: skip checks
LAND_DETECT_S = 0.5  # time on the ground before "landed" (PX4's land detector hysteresis, in outline)
REBOOT_DELAY_S = 0.4  # Commander: px4_reboot_request(..., 400_ms) after the ACK
REBOOT_SILENCE_S = 3.0  # no MAVLink while "booting"
_MISSION_MSGS = {M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, M.MAVLINK_MSG_ID_MISSION_COUNT,
                 M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
                 M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_ITEM,
                 M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ACK,
                 M.MAVLINK_MSG_ID_MISSION_SET_CURRENT}
_PARAM_MSGS = {M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, M.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
               M.MAVLINK_MSG_ID_PARAM_SET}
_REQUESTED_BY = {M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                 M.MAV_CMD_GET_HOME_POSITION: M.MAVLINK_MSG_ID_HOME_POSITION,
                 M.MAV_CMD_REQUEST_PROTOCOL_VERSION: telemetry.MSG_ID_PROTOCOL_VERSION}
_RELATIVE_FRAMES = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}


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


def _lround(x: float) -> int:
    """C's lroundf: halves away from zero."""
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


class Vehicle:
    """Commander, navigator glue and MAVLink handlers of one PX4 instance."""

    def __init__(self, config: VehicleConfig, clock: Callable[[], float], log: logging.Logger | None = None) -> None:
        self.config = config
        self.sysid = config.sysid
        self.log = log or logging.getLogger(f"sim.emulator.vehicle{config.instance}")
        self._clock = clock
        self._boot_s = 0.0  # clock() at the last boot: time_s is the time since boot
        self.time_s = clock()
        #: The boot clock's rate against the wall clock (``clock_rate`` fault): PX4 SITL's
        #: lockstep simulation time runs slower than the wall when the machine is busy, a real
        #: board's oscillator drifts by ppm. The anchor keeps the reported time continuous.
        self.boot_clock_rate = 1.0
        self._rate_anchor_s = (0.0, 0.0)  # (time_s, reported boot time) when the rate was set
        #: The vehicle's GPS time minus the wall clock (``clock_skew`` fault), seconds.
        self.gps_skew_s = 0.0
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
        self.battery = Battery()
        self._air = Wind(config.wind or WindConfig(), config.seed)
        self._noise = SensorNoise(config.noise, config.seed) if config.noise else None
        self._noisy: tuple[list[float], list[float]] | None = None
        self.faults = Faults(self)
        self.gps_ok = True
        self._gps_lost_at_s = -math.inf
        self.boots = 1
        self.command_errors = 0  # commands whose handler raised (answered FAILED)
        self.param_refusals = 0  # PARAM_SETs not used (not finite, out of range, wrong type)
        self.flight_uuid = 0
        self._reset_state()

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
        #: The stored mission, geofence and rally points (kept across reboots, as dataman keeps
        #: them); each link runs its own transfers (mission.py).
        self.missions = MissionStore()
        self._mission_peer: dict[str, Addr] = {}
        self._mission_managers = {link.name: self._mission_manager(link) for link in self.links}

    def _mission_manager(self, link: Link) -> MissionManager:
        def send(msg: mavlink2.MAVLink_message) -> None:
            link.send(msg, also_to=self._mission_peer.get(link.name))

        def note(severity: int, text: str) -> None:
            # PX4 SITL sent these ("Operation timeout", "WPM: IGN CLEAR CMD: Busy") to MAVProxy
            # on its GCS link, and none to a client of its onboard link (measured): STATUSTEXT
            # on the GCS link alone, with the trailing tab of PX4's strings.
            self.log.info("vehicle%d: %s", self.config.instance, text)
            if link is self.gcs_link:
                link.send(telemetry.statustext(severity, text + "\t"))
        return MissionManager(self.missions, self.sysid, send, note)

    def _reset_state(self) -> None:
        """Commander state at boot (parameters, battery and the environment persist)."""
        self.navigator = Navigator()
        self.controller.reset()
        self.armed = False
        self.mode = FlightMode.AUTO_LOITER
        self.user_mode = FlightMode.AUTO_LOITER
        self._mode_after_disarm = FlightMode.AUTO_LOITER
        self.failsafe = False
        self._fs_cause: str | None = None
        self._fs_action: Action | None = None
        self._fs_action_at_s = 0.0
        p = self.body.pos_ned_m
        self.home_ned_m: Vec3 = (p[0], p[1], p[2])
        self.active_setpoint: Setpoint | None = None
        self._offboard_sp: Setpoint | None = None
        self._offboard_sp_time_s = -math.inf
        self._armed_at_s = 0.0
        self._have_taken_off = False
        self._ground_time_s = LAND_DETECT_S
        self._landed_at_s = self.time_s
        self.landed = self.body.on_ground
        self._takeoff_d_m: float | None = None
        self._text_next_s: dict[str, float] = {}
        self.battery_warning = BATTERY_WARNING_NONE
        self.armed_utc_us = 0
        self.takeoff_utc_us = 0
        self._reboot_at_s: float | None = None
        if not self.gps_ok:
            self._gps_lost_at_s = -math.inf  # booting without GPS: no position at all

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

    @property
    def wind(self) -> WindConfig:
        return self._air.config

    def offboard_signal_ok(self) -> bool:
        return self.time_s - self._offboard_sp_time_s <= self.params["COM_OF_LOSS_T"]

    def position_valid(self) -> bool:
        """EKF2 keeps a horizontal position for EKF2_NOAID_TOUT of dead-reckoning after GPS loss."""
        return self.gps_ok or self.time_s - self._gps_lost_at_s < self.params["EKF2_NOAID_TOUT"] * 1e-6

    def arming_check(self) -> str | None:
        """Why arming would be refused in the current mode, None if it would not."""
        if self.user_mode.prevents_arming:
            return f"Arming denied: not possible in {self.user_mode.name}"
        if not self.gps_ok and self.user_mode is not FlightMode.OFFBOARD:
            return "Arming denied: GPS fix too low"
        if self.user_mode is FlightMode.OFFBOARD and not self.offboard_signal_ok():
            return "Arming denied: no offboard signal"
        if not self._mode_can_run(self.user_mode):
            return "Arming denied: no manual control input"
        if battery_warning(self.battery.remaining, self.params) >= BATTERY_WARNING_CRITICAL:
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
        return max(0.0, 1.0 - self.body.acc_ned_mps2[2] / dynamics.GRAVITY_M_S2)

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

    def reported_vel_ned_mps(self) -> list[float]:
        return self._noisy[1] if self._noisy else self.body.vel_ned_mps

    # ---- the fixed-rate step -------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Faults, Commander checks, then one physics step.  Called at the physics rate."""
        self.time_s = self._clock() - self._boot_s
        self.faults.apply_pending()
        if self._reboot_at_s is not None and self.time_s >= self._reboot_at_s:
            self._reboot_now()
        self._update_battery_warning()
        if self.armed:
            self._check_offboard_signal()
            self._check_position()
            self._run_failsafe_action()
        sp = self._current_setpoint() if self.armed else None
        self.active_setpoint = sp
        ext = ((0.0, 0.0, 0.0) if self.body.on_ground
               else self._air.acceleration(self.body.vel_ned_mps, dt_s, self.limits.drag_per_s))
        dynamics.step(self.body, self.controller, sp, self.limits, dt_s,
                      smooth=self.mode is not FlightMode.OFFBOARD, ext_acc_mps2=ext)
        self.battery.drain(self.thrust_ratio(), dt_s)
        if self._noise is not None and self._noise.enabled:
            self._noisy = self._noise.perturb(self.body.pos_ned_m, self.body.vel_ned_mps)
        self._update_land_detector(dt_s)
        self._update_navigation()

    def service_links(self, now_s: float) -> None:
        self.time_s = now_s - self._boot_s
        for link in self.links:
            link.service(self.time_s, self.telemetry.build)
            if not link.is_down:
                self._mission_managers[link.name].service(self.time_s)

    def _current_setpoint(self) -> Setpoint:
        if self.mode is FlightMode.OFFBOARD and self._offboard_sp is not None:
            return self._offboard_sp
        return self.navigator.setpoint(self.mode, self.body, self.params, self.home_ned_m, self.position_valid())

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
                self.takeoff_utc_us = int(time.time() * 1e6)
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
        """mode_requirements.cpp in outline: no RC and no mission here; Hold, Takeoff, Return
        and Offboard need a position; Land always runs (as Descend without a position)."""
        if mode.needs_manual_control or mode is FlightMode.AUTO_MISSION:
            return False
        if mode is FlightMode.AUTO_LAND:
            return True
        if not self.position_valid():
            return False
        if mode is FlightMode.OFFBOARD:
            return self.offboard_signal_ok()
        return True

    def _fallback(self, mode: FlightMode) -> FlightMode:
        """FailsafeBase::getSelectedAction: Hold -> Return -> Land (-> Descend) while unable to run."""
        chain = {FlightMode.AUTO_LOITER: (FlightMode.AUTO_LOITER, FlightMode.AUTO_RTL),
                 FlightMode.AUTO_RTL: (FlightMode.AUTO_RTL,)}.get(mode, (mode, FlightMode.AUTO_RTL))
        for candidate in chain:
            if self._mode_can_run(candidate):
                return candidate
        return FlightMode.AUTO_LAND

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
        reason = self.arming_check()
        if force and not self.user_mode.prevents_arming:
            # 21196 skips the checks, but not the mode's mode_req_prevent_arming: PX4 SITL refused
            # a forced arm in AUTO.LAND (measured), so Land and Return stay unarmable.
            reason = None
        if reason:
            self.statustext(M.MAV_SEVERITY_CRITICAL, reason)
            return TEMPORARILY_REJECTED
        self.armed = True
        self._armed_at_s = self.time_s
        self._have_taken_off = not self.landed
        self.home_ned_m = (self.body.pos_ned_m[0], self.body.pos_ned_m[1], self.body.pos_ned_m[2])
        self.controller.reset()
        self.flight_uuid += 1  # PX4 counts COM_FLIGHT_UUID up on every arming
        self.armed_utc_us, self.takeoff_utc_us = int(time.time() * 1e6), 0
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

    # ---- failsafes (Failsafe::checkStateAndMode, in outline) ----------------------------------
    def _clear_failsafe(self) -> None:
        self.failsafe = False
        self._fs_cause = None
        self._fs_action = None

    def _trigger_failsafe(self, cause: str, action: Action, text: str, hold_first: bool = True) -> None:
        """Act now for Hold/Disarm (or without hold_first), else hold for COM_FAIL_ACT_T first so
        the user can take over."""
        self.failsafe, self._fs_cause = True, cause
        delay_s = self.params["COM_FAIL_ACT_T"] if hold_first else 0.0
        if action in (FlightMode.AUTO_LOITER, DISARM) or delay_s <= 0 or not self._mode_can_run(FlightMode.AUTO_LOITER):
            self._fs_action, self._fs_action_at_s = action, self.time_s
        else:
            self._fs_action, self._fs_action_at_s = action, self.time_s + delay_s
            self._set_nav(FlightMode.AUTO_LOITER)
        self.statustext(M.MAV_SEVERITY_CRITICAL, text)

    def _run_failsafe_action(self) -> None:
        if self._fs_action is None or self.time_s < self._fs_action_at_s:
            return
        action, self._fs_action = self._fs_action, None
        if action == DISARM:
            self._disarm("Disarmed by failsafe", force=True)
        elif action == TERMINATE:
            self._disarm("Flight termination active", force=True)
        elif isinstance(action, FlightMode):
            self._set_nav(self._fallback(action))

    def _check_offboard_signal(self) -> None:
        """Failsafe::checkModeFallback for the offboard signal (COM_OF_LOSS_T, COM_OBL_RC_ACT)."""
        if self.user_mode is not FlightMode.OFFBOARD:
            return
        if self.offboard_signal_ok():
            if self._fs_cause == "offboard" and self.position_valid():  # mode fallbacks clear with the cause
                self._clear_failsafe()
                self._set_nav(FlightMode.OFFBOARD)
                self.statustext(M.MAV_SEVERITY_INFO, "Failsafe cleared: offboard signal regained")
            return
        if not self.failsafe:
            action = offboard_loss_action(int(self.params["COM_OBL_RC_ACT"]))
            name = action if isinstance(action, str) else action.name
            # A mode fallback (Failsafe::checkModeFallback), not a delayed action: PX4 SITL went from
            # OFFBOARD straight to Return (COM_OBL_RC_ACT 0) or Land (4), no Hold between (measured).
            self._trigger_failsafe("offboard", action, f"Failsafe activated: no offboard signal, {name}",
                                   hold_first=False)

    def _check_position(self) -> None:
        """A mode that needs a position cannot run once the estimator has none: fall back
        (Return, Land, Descend); the fallback clears when the position is back."""
        if self._fs_cause == "position":
            if self.position_valid() and self._mode_can_run(self.user_mode):
                self._clear_failsafe()
                self._set_nav(self.user_mode)
                self.statustext(M.MAV_SEVERITY_INFO, "Failsafe cleared: position regained")
            return
        if self.position_valid() or self._mode_can_run(self.mode):
            return
        target = self._fallback(self.mode)
        if not self.failsafe:
            self.failsafe, self._fs_cause = True, "position"
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: no valid position, descending")
        self._set_nav(target)

    def _update_battery_warning(self) -> None:
        """Battery warnings only escalate (battery.cpp); COM_LOW_BAT_ACT acts on each new level."""
        level = battery_warning(self.battery.remaining, self.params)
        if level <= self.battery_warning:
            return
        self.battery_warning = level
        text = f"Battery level {battery_level_name(level)}: {self.battery.remaining * 100:.0f}% remaining"
        action = low_battery_action(int(self.params["COM_LOW_BAT_ACT"]), level) if self.armed else None
        if action is None:
            self.statustext(M.MAV_SEVERITY_WARNING if level == 1 else M.MAV_SEVERITY_CRITICAL, text)
        else:
            self._trigger_failsafe("battery", action, f"Failsafe activated: {text}, {action.name}")

    # ---- faults (called by Faults on this vehicle's clock) ------------------------------------
    def apply_link_loss(self, duration_s: float) -> None:
        for link in self.links:
            link.silence(duration_s)

    def apply_gps(self, ok: bool) -> None:
        if ok == self.gps_ok:
            return
        self.gps_ok = ok
        if not ok:
            self._gps_lost_at_s = self.time_s

    def apply_battery(self, remaining: float) -> None:
        if remaining > self.battery.remaining:  # a fresh battery: the latched warning starts again
            self.battery_warning = BATTERY_WARNING_NONE
        self.battery.consumed_mah = (1.0 - remaining) * self.battery.capacity_mah

    def apply_wind(self, config: WindConfig) -> None:
        self._air.reconfigure(config)

    def apply_param(self, name: str, value: float) -> None:
        if self.params.set(name, value) is None:
            self.limits = Limits.from_params(self.params)
            for link in self.links:  # PX4 sends changed parameters to its ground stations
                link.send(telemetry.param_value(self.params, name))

    def apply_clock_rate(self, rate: float) -> None:
        self._rate_anchor_s = (self.time_s, self.reported_boot_s())
        self.boot_clock_rate = rate

    def apply_clock_skew(self, skew_s: float) -> None:
        self.gps_skew_s = skew_s

    def reported_boot_s(self) -> float:
        """The boot time the vehicle stamps its messages with (time_boot_ms, time_usec,
        TIMESYNC): ``time_s`` at the boot clock's rate."""
        since_s, reported_s = self._rate_anchor_s
        return reported_s + (self.time_s - since_s) * self.boot_clock_rate

    def apply_reboot(self) -> bool:
        """Commander's PREFLIGHT_REBOOT_SHUTDOWN(1): only disarmed, 400 ms after the ACK."""
        if self.armed:
            return False
        self._reboot_at_s = self.time_s + REBOOT_DELAY_S
        return True

    def _reboot_now(self) -> None:
        self.log.info("vehicle%d: rebooting", self.config.instance)
        for link in self.links:
            link.silence(REBOOT_SILENCE_S)
            link.reset()
        self._boot_s = self._clock() + REBOOT_SILENCE_S
        self.time_s = self._clock() - self._boot_s
        self._rate_anchor_s = (self.time_s, self.time_s)
        self.boots += 1
        self._reset_state()

    # ---- MAVLink input -------------------------------------------------------------
    def handle(self, msg: mavlink2.MAVLink_message, link: Link, addr: Addr) -> None:
        self.time_s = self._clock() - self._boot_s
        msg_id = msg.get_msgId()
        if forwarded(msg, self.sysid):
            for other in self.links:
                if other is not link:
                    other.send_raw(msg.get_msgbuf())
        if msg_id in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            self._handle_command(msg, link, addr)
        elif msg_id == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            self._accept_setpoint(setpoint_from_local(msg, self.body.yaw_rad))
        elif msg_id == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            self._accept_setpoint(setpoint_from_global(msg, self._proj, self.origin.alt_m, self.home_global()[2]))
        elif msg_id == M.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:  # PX4's Timesync: tc1 its boot time (ns), ts1 the request's
                link.send(telemetry.timesync_reply(int(self.reported_boot_s() * 1e9), msg.ts1),
                          also_to=addr)
        elif msg_id == M.MAVLINK_MSG_ID_SET_MODE:
            result = self._set_mode(msg.base_mode, *decode_custom_mode(msg.custom_mode))
            self._ack(link, addr, msg, M.MAV_CMD_DO_SET_MODE, result)
        elif msg_id in _PARAM_MSGS:
            self._handle_param(msg, link, addr)
        elif msg_id in _MISSION_MSGS:
            self._mission_peer[link.name] = addr
            self._mission_managers[link.name].handle(msg, self.time_s)
        elif msg_id == M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            if msg.target_component in (0, 1):
                link.send(services.ftp_reply(msg), also_to=addr)

    def _ack(self, link: Link, addr: Addr, msg: mavlink2.MAVLink_message, command: int, result: int) -> None:
        link.send(telemetry.command_ack(command, result, msg.get_srcSystem(), msg.get_srcComponent()), also_to=addr)

    def _handle_command(self, msg: mavlink2.MAVLink_message, link: Link, addr: Addr) -> None:
        """Every command is answered: DENIED for unusable parameters, FAILED if handling raised."""
        if msg.target_component not in (0, 1):
            self._ack(link, addr, msg, msg.command, FAILED)  # PX4: command for a component it does not know
            return
        is_int = msg.get_msgId() == M.MAVLINK_MSG_ID_COMMAND_INT
        p = (msg.param1, msg.param2, msg.param3, msg.param4,
             msg.x / 1e7 if is_int else msg.param5, msg.y / 1e7 if is_int else msg.param6,
             msg.z if is_int else msg.param7)
        relative_alt = is_int and msg.frame in _RELATIVE_FRAMES
        reason = bad_params(msg.command, p)
        if reason:
            self.statustext(M.MAV_SEVERITY_CRITICAL, reason, rate_limit_key="bad_command")
            result = DENIED
        else:
            try:
                result = self._run_command(msg.command, p, relative_alt, link, addr)
            except Exception:
                self.command_errors += 1
                self.log.exception("vehicle%d: command %d failed", self.config.instance, msg.command)
                result = FAILED
        self._ack(link, addr, msg, msg.command, result)

    def _run_command(self, cmd: int, p: tuple[float, ...], relative_alt: bool, link: Link, addr: Addr) -> int:
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = math.isfinite(p[1]) and _lround(p[1]) == FORCE_MAGIC
            action = _lround(p[0])
            if action == 1:
                return self._arm(force)
            if action == 0:
                return self._disarm("Disarmed by external command", force)
            self.statustext(M.MAV_SEVERITY_CRITICAL, f"Unsupported ARM_DISARM param: {p[0]:.3f}")
            return DENIED  # PX4 sends only the STATUSTEXT, no ACK
        if cmd == M.MAV_CMD_DO_SET_MODE:
            return self._set_mode(int(p[0]), int(p[1]), int(p[2]))
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p[6])
        if cmd == M.MAV_CMD_NAV_LAND:
            return ACCEPTED if self._change_user_mode(FlightMode.AUTO_LAND, force=True) else TEMPORARILY_REJECTED
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ACCEPTED if self._change_user_mode(FlightMode.AUTO_RTL) else TEMPORARILY_REJECTED
        if cmd == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, relative_alt)
        if cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if p[0] > 0.5 and self.armed:
                self._disarm("Flight termination active", force=True)
                return ACCEPTED
            return DENIED  # Commander: DENIED unless param1 > 0.5 and armed
        if cmd == M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            action = int(p[0])  # C truncation, as Commander's `const int param1 = cmd.param1`
            if action == 0:
                return ACCEPTED
            return ACCEPTED if action == 1 and self.apply_reboot() else DENIED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id = int(p[0] + 0.5)
            if self.telemetry.can_build(msg_id) and msg_id != M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                link.set_message_interval(msg_id, p[1], self.time_s)
                return ACCEPTED
            return FAILED
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0] + 0.5)
            link.send(telemetry.message_interval(msg_id, link.message_interval_us(msg_id)), also_to=addr)
            return ACCEPTED
        if cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                   M.MAV_CMD_GET_HOME_POSITION, M.MAV_CMD_REQUEST_PROTOCOL_VERSION):
            wanted = _REQUESTED_BY.get(cmd)
            reply = self.telemetry.build(int(p[0] + 0.5) if wanted is None else wanted)
            if reply is not None:
                link.send(reply, also_to=addr)
            return ACCEPTED if reply is not None else DENIED
        return UNSUPPORTED

    def _set_mode(self, base_mode: int, main_mode: int, sub_mode: int) -> int:
        kind, mode = parse_set_mode(base_mode, main_mode, sub_mode)
        if kind is ModeRequest.UNSUPPORTED_AUTO:
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Unsupported auto mode")
            return TEMPORARILY_REJECTED
        if mode is None:
            return ACCEPTED
        force = mode is FlightMode.AUTO_LAND
        if self._change_user_mode(mode, force=force):
            return ACCEPTED
        if mode is FlightMode.OFFBOARD:
            # PX4 SITL acked OFFBOARD without a setpoint stream ACCEPTED while armed, stayed in its
            # mode and did not enter OFFBOARD when a stream began (measured): nothing changes.
            return ACCEPTED
        return TEMPORARILY_REJECTED

    def _takeoff(self, alt_amsl_m: float) -> int:
        """Commander accepts; navigator's takeoff never descends ("Already higher than takeoff
        altitude": the target becomes the current altitude).  param7 is AMSL, NaN = MIS_TAKEOFF_ALT."""
        if math.isfinite(alt_amsl_m):
            target_d = self.origin.alt_m - alt_amsl_m
        else:
            target_d = self.home_ned_m[2] - self.params["MIS_TAKEOFF_ALT"]
            self.statustext(M.MAV_SEVERITY_INFO,
                            f"Using default takeoff altitude: {self.params['MIS_TAKEOFF_ALT']:.1f} m")
        if target_d >= self.body.pos_ned_m[2]:
            target_d = self.body.pos_ned_m[2]
            self.statustext(M.MAV_SEVERITY_CRITICAL, "Already higher than takeoff altitude")
        self._takeoff_d_m = target_d
        return ACCEPTED if self._change_user_mode(FlightMode.AUTO_TAKEOFF) else TEMPORARILY_REJECTED

    def _reposition(self, p: tuple[float, ...], relative_alt: bool) -> int:
        """Commander: param2 must be exactly MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, then Hold;
        navigator (armed only) flies to param5/6/7 (NaN: keep), at param1 m/s (<= 0: cruise)."""
        flags = int(p[1])
        if flags != M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            return UNSUPPORTED
        if not self._change_user_mode(FlightMode.AUTO_LOITER):
            return TEMPORARILY_REJECTED
        if self.armed:
            hold = self.navigator.hold_ned_m
            north, east = hold[0], hold[1]
            if math.isfinite(p[4]) and math.isfinite(p[5]):
                north, east = self._proj.to_local(p[4], p[5])
            down = self.body.pos_ned_m[2]
            if math.isfinite(p[6]):
                down = self.origin.alt_m - (p[6] + (self.home_global()[2] if relative_alt else 0.0))
            cruise = self.params["MPC_XY_CRUISE"]
            speed = min(p[0], self.params["MPC_XY_VEL_MAX"]) if math.isfinite(p[0]) and p[0] > 0 else cruise
            self.navigator.reposition((north, east, down), speed, p[3] if math.isfinite(p[3]) else math.nan)
        return ACCEPTED

    def _accept_setpoint(self, sp: Setpoint | str | None) -> None:
        """Any valid setpoint is offboard proof of life; it is tracked only in OFFBOARD."""
        if isinstance(sp, str):
            self.statustext(M.MAV_SEVERITY_CRITICAL, sp, rate_limit_key=sp)
            return
        if sp is None:
            return
        self._offboard_sp = sp
        self._offboard_sp_time_s = self.time_s

    # ---- parameters (mavlink_parameters.cpp) ------------------------------------------------
    def _handle_param(self, msg: mavlink2.MAVLink_message, link: Link, addr: Addr) -> None:
        if msg.target_component not in (0, 1):
            return
        msg_id = msg.get_msgId()
        if msg_id == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for name in self.params:
                link.send(telemetry.param_value(self.params, name), also_to=addr)
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if msg_id == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ and msg.param_index >= 0:
            name = self.params.name_at(msg.param_index) or ""
        if name not in self.params:
            self.log.info("vehicle%d: unknown param %r", self.config.instance, name[:16])  # PX4: PX4_ERR only
            return
        if msg_id == M.MAVLINK_MSG_ID_PARAM_SET:
            spec = self.params.spec(name)
            if msg.param_type != spec.type:  # PX4: "param types mismatch", nothing set, nothing sent
                self.param_refusals += 1
                self.log.warning("vehicle%d: param types mismatch param: %s", self.config.instance, name)
                return
            reason = self.params.set(name, decode_wire_value(msg.param_value, spec.type))
            if reason:  # stored and echoed as PX4 does, but not used: the old value flies on
                self.param_refusals += 1
                self.log.warning("vehicle%d: PARAM_SET stored but not used: %s", self.config.instance, reason)
                self.statustext(M.MAV_SEVERITY_WARNING, f"{name} not used (kept {self.params[name]:g})",
                                rate_limit_key=f"param:{name}")
            else:
                self.limits = Limits.from_params(self.params)
        link.send(telemetry.param_value(self.params, name), also_to=addr)

    # ---- status text -----------------------------------------------------------------------
    def statustext(self, severity: int, text: str, rate_limit_key: str | None = None) -> None:
        """STATUSTEXT on every link; repeated complaints about bad input at most once a second."""
        if rate_limit_key is not None:
            if self.time_s < self._text_next_s.get(rate_limit_key, -math.inf):
                return
            self._text_next_s[rate_limit_key] = self.time_s + 1.0
        self.log.info("vehicle%d: %s", self.config.instance, text)
        msg = telemetry.statustext(severity, text)
        for link in self.links:
            link.send(msg)
