"""Point-mass multicopter tracking PX4 trajectory setpoints (no I/O).

The controller follows PX4's PositionControl in outline: a position P loop
produces a velocity setpoint (plus feed-forward), velocities are clamped to
MPC_XY_VEL_MAX / MPC_Z_VEL_MAX_*, a velocity PID produces an acceleration
setpoint (plus feed-forward), and the acceleration is limited by thrust and by
MPC_TILTMAX_AIR with vertical priority.  The achieved acceleration follows the
command with first-order lags: horizontally the attitude loop's (the vehicle
must tilt first), vertically the motors' (SIH_T_TAU).  The caller adds the
air's drag (SIH_KDV / SIH_MASS, see disturbances.py).  NaN means "not set" per
axis, exactly as in PX4's trajectory_setpoint.

The lags and the drag were fitted to real PX4 SITL (SIH quadcopter, PX4's
defaults) with benchmarks/px4_step_response.py; tests/conformance compares.

Local frame is NED in metres with the origin at the vehicle's own start.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

from companion.structs import Vec3

from .params import Params

GRAVITY_M_S2 = 9.80665
NAN = float("nan")
# Horizontal acceleration response time constant of the emulator's default airframe (the
# parameter EMU_TILT_TAU, the emulator's own: PX4 has none, its attitude loop makes the lag).
# PX4 SITL's SIH quadcopter was fitted at 0.3 s with SIH_KDV 1 (benchmarks/px4_step_response.out.txt;
# params.SIH_FIT sets both); docs/airframe-response.md says which one the emulator flies and why.
TILT_LAG_S = 0.08
LANDED_ACC_EPS_M_S2 = 0.05

NAN3: Vec3 = (NAN, NAN, NAN)


def _finite(x: float) -> bool:
    return x == x and abs(x) != math.inf


def wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Limits:
    """Controller gains and limits, read from PX4 parameters."""

    pos_xy_p: float
    pos_z_p: float
    vel_xy_p: float
    vel_xy_i: float
    vel_xy_d: float
    vel_z_p: float
    vel_z_i: float
    vel_xy_max_mps: float
    vel_up_max_mps: float
    vel_dn_max_mps: float
    acc_hor_mps2: float
    acc_up_mps2: float
    acc_dn_mps2: float
    tilt_max_rad: float
    thrust_acc_up_mps2: float
    thrust_acc_dn_mps2: float
    yaw_p: float
    yaw_rate_auto_max_rad_s: float
    drag_per_s: float
    thrust_lag_s: float
    tilt_lag_s: float = TILT_LAG_S

    @classmethod
    def from_params(cls, p: Params) -> Limits:
        hover = max(p["MPC_THR_HOVER"], 0.05)
        return cls(
            pos_xy_p=p["MPC_XY_P"],
            pos_z_p=p["MPC_Z_P"],
            vel_xy_p=p["MPC_XY_VEL_P_ACC"],
            vel_xy_i=p["MPC_XY_VEL_I_ACC"],
            vel_xy_d=p["MPC_XY_VEL_D_ACC"],
            vel_z_p=p["MPC_Z_VEL_P_ACC"],
            vel_z_i=p["MPC_Z_VEL_I_ACC"],
            vel_xy_max_mps=p["MPC_XY_VEL_MAX"],
            vel_up_max_mps=p["MPC_Z_VEL_MAX_UP"],
            vel_dn_max_mps=p["MPC_Z_VEL_MAX_DN"],
            acc_hor_mps2=p["MPC_ACC_HOR"],
            acc_up_mps2=p["MPC_ACC_UP_MAX"],
            acc_dn_mps2=p["MPC_ACC_DOWN_MAX"],
            tilt_max_rad=math.radians(min(max(p["MPC_TILTMAX_AIR"], 1.0), 89.0)),
            thrust_acc_up_mps2=GRAVITY_M_S2 * (p["MPC_THR_MAX"] / hover - 1.0),
            thrust_acc_dn_mps2=GRAVITY_M_S2 * (1.0 - p["MPC_THR_MIN"] / hover),
            yaw_p=p["MC_YAW_P"],
            yaw_rate_auto_max_rad_s=math.radians(p["MPC_YAWRAUTO_MAX"]),
            drag_per_s=p["SIH_KDV"] / p["SIH_MASS"],
            thrust_lag_s=p["SIH_T_TAU"],
            tilt_lag_s=p["EMU_TILT_TAU"],
        )


@dataclass(frozen=True)
class Setpoint:
    """PX4 trajectory_setpoint: NaN components are not controlled."""

    pos_ned_m: Vec3 = NAN3
    vel_ned_mps: Vec3 = NAN3
    acc_ned_mps2: Vec3 = NAN3
    yaw_rad: float = NAN
    yaw_rate_rad_s: float = NAN

    @functools.cached_property
    def is_valid(self) -> bool:
        """PositionControl::_inputValid: every axis has some setpoint, and x/y come in pairs
        (once per setpoint: a setpoint is flown for many physics steps)."""
        p, v, a = self.pos_ned_m, self.vel_ned_mps, self.acc_ned_mps2
        for i in range(3):
            if not (_finite(p[i]) or _finite(v[i]) or _finite(a[i])):
                return False
        return all(_finite(s[0]) == _finite(s[1]) for s in (p, v, a))


# PX4's generateFailsafeSetpoint with a valid velocity estimate: brake to a stop.
BRAKE = Setpoint(vel_ned_mps=(0.0, 0.0, 0.0))


@dataclass
class Body:
    """Kinematic state of the point mass."""

    pos_ned_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel_ned_mps: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc_ned_mps2: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    ground_d_m: float = 0.0
    on_ground: bool = True


@dataclass
class Controller:
    """Controller memory: integrators, smoothed velocity setpoint, last outputs."""

    vel_int: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    smoothed_vel_sp: list[float] | None = None
    vel_sp_mps: Vec3 = NAN3
    acc_sp_mps2: Vec3 = NAN3

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]
        self.smoothed_vel_sp = None
        self.vel_sp_mps = NAN3
        self.acc_sp_mps2 = NAN3


def _clamp_norm_xy(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > limit > 0.0:
        s = limit / n
        return x * s, y * s
    return x, y


def _velocity_setpoint(body: Body, sp: Setpoint, lim: Limits) -> list[float]:
    vel_sp = [NAN, NAN, NAN]
    gains = (lim.pos_xy_p, lim.pos_xy_p, lim.pos_z_p)
    for i in range(3):
        ff = sp.vel_ned_mps[i]
        if _finite(sp.pos_ned_m[i]):
            vel_sp[i] = gains[i] * (sp.pos_ned_m[i] - body.pos_ned_m[i]) + (ff if _finite(ff) else 0.0)
        elif _finite(ff):
            vel_sp[i] = ff
    if _finite(vel_sp[0]):
        vel_sp[0], vel_sp[1] = _clamp_norm_xy(vel_sp[0], vel_sp[1], lim.vel_xy_max_mps)
    if _finite(vel_sp[2]):
        vel_sp[2] = min(max(vel_sp[2], -lim.vel_up_max_mps), lim.vel_dn_max_mps)
    return vel_sp


def _smooth(ctl: Controller, vel_sp: list[float], body: Body, lim: Limits, dt_s: float) -> list[float]:
    """Rate-limit the velocity setpoint by MPC_ACC_HOR / MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX,
    standing in for the jerk-limited trajectory generator of PX4's auto modes."""
    prev = ctl.smoothed_vel_sp or list(body.vel_ned_mps)
    out = list(vel_sp)
    if _finite(vel_sp[0]):
        dx, dy = _clamp_norm_xy(vel_sp[0] - prev[0], vel_sp[1] - prev[1], lim.acc_hor_mps2 * dt_s)
        out[0], out[1] = prev[0] + dx, prev[1] + dy
    if _finite(vel_sp[2]):
        dz = vel_sp[2] - prev[2]
        out[2] = prev[2] + min(max(dz, -lim.acc_up_mps2 * dt_s), lim.acc_dn_mps2 * dt_s)
    ctl.smoothed_vel_sp = [o if _finite(o) else b for o, b in zip(out, body.vel_ned_mps)]
    return out


def _acceleration_setpoint(
    body: Body, ctl: Controller, sp: Setpoint, vel_sp: list[float], lim: Limits, dt_s: float
) -> list[float]:
    p_gain = (lim.vel_xy_p, lim.vel_xy_p, lim.vel_z_p)
    i_gain = (lim.vel_xy_i, lim.vel_xy_i, lim.vel_z_i)
    d_gain = (lim.vel_xy_d, lim.vel_xy_d, 0.0)
    acc = [0.0, 0.0, 0.0]
    for i in range(3):
        ff = sp.acc_ned_mps2[i]
        a = ff if _finite(ff) else 0.0
        if _finite(vel_sp[i]):
            err = vel_sp[i] - body.vel_ned_mps[i]
            ctl.vel_int[i] = min(max(ctl.vel_int[i] + i_gain[i] * err * dt_s, -GRAVITY_M_S2), GRAVITY_M_S2)
            a += p_gain[i] * err + ctl.vel_int[i] - d_gain[i] * body.acc_ned_mps2[i]
        acc[i] = a
    # Thrust limits first (vertical priority), then the tilt limit on what is left.
    acc[2] = min(max(acc[2], -lim.thrust_acc_up_mps2), lim.thrust_acc_dn_mps2)
    acc[0], acc[1] = _clamp_norm_xy(acc[0], acc[1], (GRAVITY_M_S2 - acc[2]) * math.tan(lim.tilt_max_rad))
    return acc


def _yaw_rate(body: Body, sp: Setpoint, lim: Limits) -> float:
    if _finite(sp.yaw_rad):
        rate = lim.yaw_p * wrap_pi(sp.yaw_rad - body.yaw_rad)
        return min(max(rate, -lim.yaw_rate_auto_max_rad_s), lim.yaw_rate_auto_max_rad_s)
    if _finite(sp.yaw_rate_rad_s):
        return sp.yaw_rate_rad_s
    return 0.0


def step(
    body: Body,
    ctl: Controller,
    sp: Setpoint | None,
    lim: Limits,
    dt_s: float,
    smooth: bool = False,
    ext_acc_mps2: Vec3 = (0.0, 0.0, 0.0),
) -> None:
    """Advance one fixed step.  sp None means motors off: the mass falls or rests."""
    if sp is None:
        ctl.reset()
        cmd = [0.0, 0.0, GRAVITY_M_S2]
        body.acc_ned_mps2 = list(cmd)
        body.yaw_rate_rad_s = 0.0
    else:
        if not sp.is_valid:
            sp = BRAKE
        vel_sp = _velocity_setpoint(body, sp, lim)
        if smooth:
            vel_sp = _smooth(ctl, vel_sp, body, lim, dt_s)
        else:
            ctl.smoothed_vel_sp = None
        cmd = _acceleration_setpoint(body, ctl, sp, vel_sp, lim, dt_s)
        ctl.vel_sp_mps = (vel_sp[0], vel_sp[1], vel_sp[2])
        ctl.acc_sp_mps2 = (cmd[0], cmd[1], cmd[2])
        a_xy = dt_s / (lim.tilt_lag_s + dt_s)
        a_z = dt_s / (lim.thrust_lag_s + dt_s)
        acc = body.acc_ned_mps2
        acc[0] += a_xy * (cmd[0] - acc[0])
        acc[1] += a_xy * (cmd[1] - acc[1])
        acc[2] += a_z * (cmd[2] - acc[2])
        body.yaw_rate_rad_s = _yaw_rate(body, sp, lim)

    acc = [body.acc_ned_mps2[i] + ext_acc_mps2[i] for i in range(3)]
    vel, pos = body.vel_ned_mps, body.pos_ned_m
    for i in range(3):
        vel[i] += acc[i] * dt_s
        pos[i] += vel[i] * dt_s

    if pos[2] >= body.ground_d_m and acc[2] >= -LANDED_ACC_EPS_M_S2:
        # Resting on (or pressed into) the ground: no sliding, no sinking.
        pos[2] = body.ground_d_m
        vel[0] = vel[1] = vel[2] = 0.0
        body.acc_ned_mps2 = [0.0, 0.0, 0.0]
        body.yaw_rate_rad_s = 0.0
        body.on_ground = True
        ctl.vel_int = [0.0, 0.0, 0.0]
        return
    if pos[2] > body.ground_d_m:
        pos[2] = body.ground_d_m
        vel[2] = min(vel[2], 0.0)
    body.on_ground = False
    body.yaw_rad = wrap_pi(body.yaw_rad + body.yaw_rate_rad_s * dt_s)


def attitude_rad(acc_ned_mps2: list[float], yaw_rad: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw of a multicopter producing this kinematic acceleration."""
    ax, ay, az = acc_ned_mps2
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    fwd, right = c * ax + s * ay, -s * ax + c * ay
    up = GRAVITY_M_S2 - az
    pitch = math.atan2(-fwd, up)
    roll = math.atan2(right, math.hypot(fwd, up))
    return roll, pitch, yaw_rad


def quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Hamilton quaternion (w, x, y, z) from ZYX Euler angles, body FRD to NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
