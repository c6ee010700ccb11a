"""SET_POSITION_TARGET_* -> trajectory setpoint, as PX4's mavlink_receiver.cpp reads them (no I/O).

Per-component ignore bits in type_mask; LOCAL_NED and BODY_NED (velocity and acceleration
rotated by yaw; position not supported) for the local message, GLOBAL(_INT) and
GLOBAL_RELATIVE_ALT(_INT) for the global one.  A message PX4 ignores comes back as the text
of the STATUSTEXT PX4 sends; one for another component comes back as None.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from companion.structs import Vec3

from .dynamics import NAN, Setpoint
from .geo import LocalProjection

__all__ = ["setpoint_from_global", "setpoint_from_local"]

M = mavlink2
_POS_BITS = (1, 2, 4)
_VEL_BITS = (8, 16, 32)
_ACC_BITS = (64, 128, 256)
_FORCE_BIT = 512
_YAW_BIT = 1024
_YAW_RATE_BIT = 2048


def _masked(values: tuple[float, float, float], mask: int, bits: tuple[int, int, int]) -> Vec3:
    return tuple(NAN if mask & b else float(x) for x, b in zip(values, bits))  # type: ignore[return-value]


def _any_finite(v: Vec3) -> bool:
    return any(x == x for x in v)


def setpoint_from_local(m: mavlink2.MAVLink_message, yaw_rad: float) -> Setpoint | str | None:
    if m.target_component not in (0, 1):
        return None
    mask = m.type_mask
    if m.coordinate_frame == M.MAV_FRAME_LOCAL_NED:
        pos = _masked((m.x, m.y, m.z), mask, _POS_BITS)
        vel = _masked((m.vx, m.vy, m.vz), mask, _VEL_BITS)
        acc = _masked((m.afx, m.afy, m.afz), mask, _ACC_BITS)
    elif m.coordinate_frame == M.MAV_FRAME_BODY_NED:
        # PX4 rotates body velocity by yaw and acceleration by the attitude; position is not supported.
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        pos = vel = acc = (NAN, NAN, NAN)
        if not mask & (8 | 16 | 32):
            vel = (c * m.vx - s * m.vy, s * m.vx + c * m.vy, float(m.vz))
        if not mask & (64 | 128 | 256):
            acc = (c * m.afx - s * m.afy, s * m.afx + c * m.afy, float(m.afz))
    else:
        return f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {m.coordinate_frame} unsupported"
    return _finish(pos, vel, acc, mask, m.yaw, m.yaw_rate, "SET_POSITION_TARGET_LOCAL_NED")


def setpoint_from_global(m: mavlink2.MAVLink_message, proj: LocalProjection, origin_alt_m: float,
                         home_alt_m: float) -> Setpoint | str | None:
    if m.target_component not in (0, 1):
        return None
    mask = m.type_mask
    frame = m.coordinate_frame
    if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
        alt_amsl = m.alt
    elif frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        alt_amsl = m.alt + home_alt_m
    else:
        return f"SET_POSITION_TARGET_GLOBAL_INT coordinate frame {frame} unsupported"
    north, east = proj.to_local(m.lat_int / 1e7, m.lon_int / 1e7)
    pos = _masked((north, east, origin_alt_m - alt_amsl), mask, _POS_BITS)
    vel = _masked((m.vx, m.vy, m.vz), mask, _VEL_BITS)
    acc = _masked((m.afx, m.afy, m.afz), mask, _ACC_BITS)
    return _finish(pos, vel, acc, mask, m.yaw, m.yaw_rate, "SET_POSITION_TARGET_GLOBAL_INT")


def _finish(pos: Vec3, vel: Vec3, acc: Vec3, mask: int, yaw: float, yaw_rate: float, name: str) -> Setpoint | str:
    if _any_finite(acc) and mask & _FORCE_BIT:
        return f"{name} force not supported"
    if not (_any_finite(pos) or _any_finite(vel) or _any_finite(acc)):
        return f"{name} invalid"
    return Setpoint(pos, vel, acc, NAN if mask & _YAW_BIT else float(yaw),
                    NAN if mask & _YAW_RATE_BIT else float(yaw_rate))
