"""PX4 parameters the emulator honours, with PX4's names, types, defaults and ranges.

Clients read and write these over the MAVLink parameter protocol (MAVSDK's
``set_takeoff_altitude`` is a PARAM_SET of MIS_TAKEOFF_ALT), and the dynamics
and commander read them on every step, so a write changes behaviour at once.

PX4 stores whatever a PARAM_SET of the right type carries, NaN and values outside
its metadata's @min/@max included, and reports it back (measured on PX4 SITL
v1.17: MIS_TAKEOFF_ALT NaN, -5 and 1e6, COM_OBL_RC_ACT 99 all echoed and read
back; a takeoff with MIS_TAKEOFF_ALT NaN then wedged PX4 SITL, no more
MAVLink). So does this table (:meth:`Params.set`, :meth:`Params.reported`), but
a value that is not finite, outside the range or not an integer for INT32 is
not *used*: the vehicle flies on with the last usable value, so a bad write
cannot break the emulator, and the caller says so.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from enum import IntEnum


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values PX4 uses."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: ParamType
    default: float
    min: float
    max: float

    def refusal(self, value: float) -> str | None:
        """Why value cannot be stored, None if it can."""
        if not math.isfinite(value):
            return f"{self.name}: {value} is not a finite number"
        if not self.min <= value <= self.max:
            return f"{self.name}: {value:g} is outside [{self.min:g}, {self.max:g}]"
        if self.type is ParamType.INT32 and value != round(value):
            return f"{self.name}: {value:g} is not an integer"
        return None


_I, _F = ParamType.INT32, ParamType.REAL32

# Defaults and @min/@max from PX4's module.yaml / *_params.c files (v1.14/v1.15). Where PX4
# gives no @max (MIS_TAKEOFF_ALT, NAV_ACC_RAD...) the bound is a sane one of ours.
PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("BAT_CRIT_THR", _F, 0.07, 0.05, 0.25),
    ParamSpec("BAT_EMERGEN_THR", _F, 0.05, 0.03, 0.1),
    ParamSpec("BAT_LOW_THR", _F, 0.15, 0.12, 0.5),
    ParamSpec("COM_DISARM_LAND", _F, 2.0, -1.0, 20.0),
    ParamSpec("COM_DISARM_PRFLT", _F, 10.0, -1.0, 20.0),
    ParamSpec("COM_FAIL_ACT_T", _F, 5.0, 0.0, 25.0),
    ParamSpec("COM_LOW_BAT_ACT", _I, 0, 0, 3),
    ParamSpec("COM_OBL_RC_ACT", _I, 0, 0, 7),
    ParamSpec("COM_OF_LOSS_T", _F, 1.0, 0.0, 60.0),
    ParamSpec("EKF2_NOAID_TOUT", _I, 5_000_000, 500_000, 10_000_000),
    ParamSpec("MAV_SYS_ID", _I, 1, 1, 250),
    ParamSpec("MC_YAW_P", _F, 2.8, 0.0, 5.0),
    ParamSpec("MIS_TAKEOFF_ALT", _F, 2.5, 0.0, 80.0),
    ParamSpec("MPC_ACC_DOWN_MAX", _F, 3.0, 2.0, 15.0),
    ParamSpec("MPC_ACC_HOR", _F, 3.0, 2.0, 15.0),
    ParamSpec("MPC_ACC_UP_MAX", _F, 4.0, 1.0, 15.0),
    ParamSpec("MPC_LAND_SPEED", _F, 0.7, 0.6, 4.0),
    ParamSpec("MPC_THR_HOVER", _F, 0.5, 0.1, 0.8),
    ParamSpec("MPC_THR_MAX", _F, 1.0, 0.0, 1.0),
    ParamSpec("MPC_THR_MIN", _F, 0.12, 0.05, 1.0),
    ParamSpec("MPC_TILTMAX_AIR", _F, 45.0, 20.0, 89.0),
    ParamSpec("MPC_TKO_SPEED", _F, 1.5, 1.0, 5.0),
    ParamSpec("MPC_XY_CRUISE", _F, 5.0, 3.0, 20.0),
    ParamSpec("MPC_XY_P", _F, 0.95, 0.0, 2.0),
    ParamSpec("MPC_XY_VEL_D_ACC", _F, 0.2, 0.1, 2.0),
    ParamSpec("MPC_XY_VEL_I_ACC", _F, 0.4, 0.0, 60.0),
    ParamSpec("MPC_XY_VEL_MAX", _F, 12.0, 0.0, 20.0),
    ParamSpec("MPC_XY_VEL_P_ACC", _F, 1.8, 1.2, 5.0),
    ParamSpec("MPC_YAWRAUTO_MAX", _F, 45.0, 0.0, 360.0),
    ParamSpec("MPC_Z_P", _F, 1.0, 0.0, 1.5),
    ParamSpec("MPC_Z_VEL_I_ACC", _F, 2.0, 0.2, 3.0),
    ParamSpec("MPC_Z_VEL_MAX_DN", _F, 1.5, 0.5, 4.0),
    ParamSpec("MPC_Z_VEL_MAX_UP", _F, 3.0, 0.5, 8.0),
    ParamSpec("MPC_Z_VEL_P_ACC", _F, 4.0, 2.0, 15.0),
    ParamSpec("NAV_ACC_RAD", _F, 10.0, 0.05, 200.0),
    ParamSpec("NAV_MC_ALT_RAD", _F, 0.8, 0.05, 200.0),
    ParamSpec("RTL_RETURN_ALT", _F, 30.0, 0.0, 150.0),
    # PX4's SIH quadcopter (sih_params.yaml), the airframe real PX4 SITL flies here: linear drag
    # force SIH_KDV x air-relative velocity on a SIH_MASS body, motor time constant SIH_T_TAU.
    # PX4 gives only min 0 (none for SIH_T_TAU); the maxima, and SIH_MASS's 0.1 (it divides),
    # are ours.
    ParamSpec("SIH_KDV", _F, 0.1, 0.0, 10.0),  # PX4 SIH: 1.0 (see dynamics.TILT_LAG_S)
    ParamSpec("SIH_MASS", _F, 1.0, 0.1, 100.0),
    ParamSpec("SIH_T_TAU", _F, 0.05, 0.0, 1.0),
    # The emulator's own (PX4 has no such parameter: its attitude loop tilts the body): the
    # time constant (s) of the horizontal acceleration's first-order response (dynamics.py).
    ParamSpec("EMU_TILT_TAU", _F, 0.08, 0.0, 2.0),
)

#: PX4 SITL's SIH quadcopter as fitted to its step responses (benchmarks/px4_step_response.py):
#: drag 1 N/(m/s) on 1 kg and a 0.3 s tilt lag. ``--px4-param`` takes these.
SIH_FIT: dict[str, float] = {"SIH_KDV": 1.0, "EMU_TILT_TAU": 0.3}


def encode_wire_value(value: float, ptype: ParamType) -> float:
    """PARAM_VALUE.param_value as PX4 sends it: INT32 bytes reinterpreted as a float
    (PX4 advertises MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""
    if ptype is ParamType.INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_wire_value(wire: float, ptype: ParamType) -> float:
    """Inverse of encode_wire_value, for PARAM_SET."""
    if ptype is ParamType.INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class Params:
    """One vehicle's parameter table, in PX4's alphabetical index order."""

    def __init__(self, overrides: Mapping[str, float] | None = None) -> None:
        self._specs = {s.name: s for s in sorted(PX4_PARAMS, key=lambda s: s.name)}
        self._index = {name: i for i, name in enumerate(self._specs)}
        self._values = {s.name: float(s.default) for s in self._specs.values()}
        self._reported: dict[str, float] = {}  # stored as PX4 does but not used (see set)
        for name, value in (overrides or {}).items():
            if name not in self._specs:
                raise KeyError(f"unknown PX4 parameter {name!r}")
            reason = self._specs[name].refusal(float(value))
            if reason:
                raise ValueError(f"parameter {reason}")
            self._values[name] = float(value)

    def __getitem__(self, name: str) -> float:
        """The value the vehicle uses (the last usable one written)."""
        return self._values[name]

    def reported(self, name: str) -> float:
        """The value PARAM_VALUE reports: the last one written, as PX4 stores it."""
        return self._reported.get(name, self._values[name])

    def __contains__(self, name: object) -> bool:
        return name in self._values

    def __len__(self) -> int:
        return len(self._values)

    def __iter__(self) -> Iterator[str]:
        return iter(self._specs)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index(self, name: str) -> int:
        return self._index[name]

    def name_at(self, index: int) -> str | None:
        names = list(self._specs)
        return names[index] if 0 <= index < len(names) else None

    def set(self, name: str, value: float) -> str | None:
        """Store value as PX4 does; None if it is also used, else why not (not finite, out of
        range, not an integer for INT32: the vehicle keeps using the old value, and reports the
        new one, as PX4 would). An unknown name stores nothing."""
        spec = self._specs.get(name)
        if spec is None:
            return f"unknown parameter {name!r}"
        reason = spec.refusal(value)
        if reason is None:
            self._values[name] = float(value)
            self._reported.pop(name, None)
        else:
            self._reported[name] = float(value)
        return reason
