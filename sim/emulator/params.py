"""PX4 parameters the emulator honours, with PX4's names, types and defaults.

Clients read and write these over the MAVLink parameter protocol (MAVSDK's
``set_takeoff_altitude`` is a PARAM_SET of MIS_TAKEOFF_ALT), and the dynamics
and commander read them on every step, so a write changes behaviour at once.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Iterator, Mapping


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values PX4 uses."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: ParamType
    default: float


_I, _F = ParamType.INT32, ParamType.REAL32

# Defaults from PX4's module.yaml / *_params.c files (v1.14/v1.15).
PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_DISARM_LAND", _F, 2.0),
    ParamSpec("COM_DISARM_PRFLT", _F, 10.0),
    ParamSpec("COM_FAIL_ACT_T", _F, 5.0),
    ParamSpec("COM_OBL_RC_ACT", _I, 0),
    ParamSpec("COM_OF_LOSS_T", _F, 1.0),
    ParamSpec("MAV_SYS_ID", _I, 1),
    ParamSpec("MC_YAW_P", _F, 2.8),
    ParamSpec("MIS_TAKEOFF_ALT", _F, 2.5),
    ParamSpec("MPC_ACC_DOWN_MAX", _F, 3.0),
    ParamSpec("MPC_ACC_HOR", _F, 3.0),
    ParamSpec("MPC_ACC_UP_MAX", _F, 4.0),
    ParamSpec("MPC_LAND_SPEED", _F, 0.7),
    ParamSpec("MPC_THR_HOVER", _F, 0.5),
    ParamSpec("MPC_THR_MAX", _F, 1.0),
    ParamSpec("MPC_THR_MIN", _F, 0.12),
    ParamSpec("MPC_TILTMAX_AIR", _F, 45.0),
    ParamSpec("MPC_TKO_SPEED", _F, 1.5),
    ParamSpec("MPC_XY_CRUISE", _F, 5.0),
    ParamSpec("MPC_XY_P", _F, 0.95),
    ParamSpec("MPC_XY_VEL_D_ACC", _F, 0.2),
    ParamSpec("MPC_XY_VEL_I_ACC", _F, 0.4),
    ParamSpec("MPC_XY_VEL_MAX", _F, 12.0),
    ParamSpec("MPC_XY_VEL_P_ACC", _F, 1.8),
    ParamSpec("MPC_YAWRAUTO_MAX", _F, 45.0),
    ParamSpec("MPC_Z_P", _F, 1.0),
    ParamSpec("MPC_Z_VEL_I_ACC", _F, 2.0),
    ParamSpec("MPC_Z_VEL_MAX_DN", _F, 1.5),
    ParamSpec("MPC_Z_VEL_MAX_UP", _F, 3.0),
    ParamSpec("MPC_Z_VEL_P_ACC", _F, 4.0),
    ParamSpec("NAV_ACC_RAD", _F, 10.0),
    ParamSpec("NAV_MC_ALT_RAD", _F, 0.8),
    ParamSpec("RTL_RETURN_ALT", _F, 30.0),
)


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
        for name, value in (overrides or {}).items():
            if not self.set(name, value):
                raise KeyError(f"unknown PX4 parameter {name!r}")

    def __getitem__(self, name: str) -> float:
        return self._values[name]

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

    def set(self, name: str, value: float) -> bool:
        """Store value (rounded for INT32 params); False if PX4 has no such parameter here."""
        spec = self._specs.get(name)
        if spec is None:
            return False
        self._values[name] = float(round(value)) if spec.type is ParamType.INT32 else float(value)
        return True
