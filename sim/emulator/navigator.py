"""Setpoints for PX4's autonomous modes (PX4's navigator + flight tasks, in outline).

Takeoff climbs at MPC_TKO_SPEED to the takeoff altitude and reports done
within NAV_MC_ALT_RAD; Hold brakes to the stopping point and holds it, or flies
to a DO_REPOSITION target at MPC_XY_CRUISE (or the commanded ground speed) and
holds there; Land descends at MPC_Z_VEL_MAX_DN above 10 m, MPC_LAND_SPEED below
5 m, and without a valid position it is PX4's Descend (level, no horizontal
control: the wind carries it); Return climbs to RTL_RETURN_ALT, flies home at
MPC_XY_CRUISE and lands there.  All positions are local NED (home at the
vehicle's own start).
"""

from __future__ import annotations

import math
from enum import Enum

from companion.structs import Vec3

from .dynamics import NAN, Body, Setpoint
from .modes import FlightMode
from .params import Params

__all__ = ["Navigator", "RtlPhase"]

LAND_ALT1_M = 10.0  # MPC_LAND_ALT1
LAND_ALT2_M = 5.0  # MPC_LAND_ALT2


class RtlPhase(Enum):
    CLIMB = "climb"
    RETURN = "return"
    LAND = "land"


class Navigator:
    """Holds the targets of the current auto mode; one per vehicle."""

    def __init__(self) -> None:
        self.hold_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.hold_yaw_rad = 0.0
        self.takeoff_d_m = 0.0
        self.rtl_phase = RtlPhase.CLIMB
        self.rtl_d_m = 0.0
        self.goto_ned_m: Vec3 | None = None  # DO_REPOSITION target, while flying there
        self.goto_speed_mps = 0.0
        self.goto_yaw_rad = NAN

    def enter(self, mode: FlightMode, body: Body, params: Params, home_ned_m: tuple[float, float, float],
              takeoff_d_m: float | None = None) -> None:
        """Latch targets when a mode starts."""
        pos, vel = body.pos_ned_m, body.vel_ned_mps
        acc = max(params["MPC_ACC_HOR"], 0.1)
        # Stopping point, as PX4's Hold computes it from the braking distance.
        self.hold_ned_m = (
            pos[0] + vel[0] * abs(vel[0]) / (2 * acc),
            pos[1] + vel[1] * abs(vel[1]) / (2 * acc),
            pos[2],
        )
        self.hold_yaw_rad = body.yaw_rad
        self.goto_ned_m = None
        if mode is FlightMode.AUTO_TAKEOFF:
            default_d = home_ned_m[2] - params["MIS_TAKEOFF_ALT"]
            self.takeoff_d_m = takeoff_d_m if takeoff_d_m is not None else default_d
        if mode is FlightMode.AUTO_RTL:
            self.rtl_phase = RtlPhase.CLIMB
            self.rtl_d_m = min(pos[2], home_ned_m[2] - params["RTL_RETURN_ALT"])

    def reposition(self, target_ned_m: Vec3, speed_mps: float, yaw_rad: float) -> None:
        """Navigator's reposition triplet: fly to target in Hold, then hold there."""
        self.goto_ned_m, self.goto_speed_mps, self.goto_yaw_rad = target_ned_m, speed_mps, yaw_rad

    def hold_at_takeoff_altitude(self) -> None:
        """Loiter at the takeoff waypoint's altitude, not where the acceptance radius was crossed."""
        self.hold_ned_m = (self.hold_ned_m[0], self.hold_ned_m[1], self.takeoff_d_m)

    def takeoff_done(self, body: Body, params: Params) -> bool:
        return abs(body.pos_ned_m[2] - self.takeoff_d_m) <= params["NAV_MC_ALT_RAD"] or \
            body.pos_ned_m[2] < self.takeoff_d_m

    def setpoint(self, mode: FlightMode, body: Body, params: Params,
                 home_ned_m: tuple[float, float, float], position_valid: bool = True) -> Setpoint:
        if mode is FlightMode.AUTO_TAKEOFF:
            climb = min(params["MPC_TKO_SPEED"], params["MPC_Z_P"] * (body.pos_ned_m[2] - self.takeoff_d_m))
            return Setpoint(pos_ned_m=(self.hold_ned_m[0], self.hold_ned_m[1], NAN),
                            vel_ned_mps=(NAN, NAN, -max(climb, 0.0)), yaw_rad=self.hold_yaw_rad)
        if mode is FlightMode.AUTO_LAND:
            if not position_valid:  # PX4's Descend: level attitude, land speed, no xy control
                return Setpoint(vel_ned_mps=(NAN, NAN, params["MPC_LAND_SPEED"]), acc_ned_mps2=(0.0, 0.0, NAN),
                                yaw_rad=self.hold_yaw_rad)
            return self._land(body, params, self.hold_ned_m[0], self.hold_ned_m[1])
        if mode is FlightMode.AUTO_RTL:
            return self._rtl(body, params, home_ned_m)
        if self.goto_ned_m is not None:
            return self._goto(body, params)
        return Setpoint(pos_ned_m=self.hold_ned_m, yaw_rad=self.hold_yaw_rad)

    def _goto(self, body: Body, params: Params) -> Setpoint:
        target = self.goto_ned_m
        assert target is not None
        sp = self._fly_to(body, params, target, self.goto_speed_mps)
        if sp is None:  # arrived: hold the target itself
            self.hold_ned_m, self.goto_ned_m = target, None
            if self.goto_yaw_rad == self.goto_yaw_rad:
                self.hold_yaw_rad = self.goto_yaw_rad
            return Setpoint(pos_ned_m=self.hold_ned_m, yaw_rad=self.hold_yaw_rad)
        if self.goto_yaw_rad == self.goto_yaw_rad:
            sp = Setpoint(sp.pos_ned_m, sp.vel_ned_mps, yaw_rad=self.goto_yaw_rad)
        return sp

    def _fly_to(self, body: Body, params: Params, target: Vec3, speed_mps: float,
                arrive_m: float = 1.0) -> Setpoint | None:
        """Straight at target's north/east at up to speed_mps, holding target's altitude,
        facing the way it flies; None once within arrive_m and slower than 1 m/s."""
        pos = body.pos_ned_m
        dn, de = target[0] - pos[0], target[1] - pos[1]
        dist = math.hypot(dn, de)
        if dist <= arrive_m and math.hypot(*body.vel_ned_mps[:2]) < 1.0:
            return None
        speed = min(speed_mps, params["MPC_XY_P"] * dist)
        scale = speed / dist if dist > 1e-6 else 0.0
        return Setpoint(pos_ned_m=(NAN, NAN, target[2]), vel_ned_mps=(dn * scale, de * scale, NAN),
                        yaw_rad=math.atan2(de, dn) if dist > 1.0 else self.hold_yaw_rad)

    def _land(self, body: Body, params: Params, north_m: float, east_m: float) -> Setpoint:
        agl = body.ground_d_m - body.pos_ned_m[2]
        slow, fast = params["MPC_LAND_SPEED"], params["MPC_Z_VEL_MAX_DN"]
        frac = min(max((agl - LAND_ALT2_M) / (LAND_ALT1_M - LAND_ALT2_M), 0.0), 1.0)
        return Setpoint(pos_ned_m=(north_m, east_m, NAN), vel_ned_mps=(NAN, NAN, slow + frac * (fast - slow)),
                        yaw_rad=self.hold_yaw_rad)

    def _rtl(self, body: Body, params: Params, home: tuple[float, float, float]) -> Setpoint:
        pos = body.pos_ned_m
        if self.rtl_phase is RtlPhase.CLIMB:
            if pos[2] <= self.rtl_d_m + params["NAV_MC_ALT_RAD"]:
                self.rtl_phase = RtlPhase.RETURN
            return Setpoint(pos_ned_m=(self.hold_ned_m[0], self.hold_ned_m[1], self.rtl_d_m),
                            yaw_rad=self.hold_yaw_rad)
        if self.rtl_phase is RtlPhase.RETURN:
            sp = self._fly_to(body, params, (home[0], home[1], self.rtl_d_m), params["MPC_XY_CRUISE"],
                              arrive_m=params["NAV_ACC_RAD"])
            if sp is not None:
                return sp
            self.rtl_phase = RtlPhase.LAND
        return self._land(body, params, home[0], home[1])
