"""PX4 flight modes as PX4 puts them on the wire.

PX4 packs its navigation state into HEARTBEAT.custom_mode as
``main_mode << 16 | sub_mode << 24`` (src/modules/commander/px4_custom_mode.h).
MAVSDK and QGroundControl decode exactly this, so the emulator must encode it
the same way or clients report "unknown" flight modes.
"""

from __future__ import annotations

from enum import Enum, IntEnum

__all__ = [
    "AutoSubMode", "FlightMode", "MainMode", "ModeRequest", "decode_custom_mode", "encode_custom_mode",
    "heartbeat_base_mode", "mode_from_custom", "parse_set_mode",
]

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128


class MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE_* from px4_custom_mode.h."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO_* from px4_custom_mode.h."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class FlightMode(Enum):
    """The PX4 navigation states a client can select or observe here."""

    MANUAL = (MainMode.MANUAL, 0)
    ALTCTL = (MainMode.ALTCTL, 0)
    POSCTL = (MainMode.POSCTL, 0)
    ACRO = (MainMode.ACRO, 0)
    OFFBOARD = (MainMode.OFFBOARD, 0)
    STABILIZED = (MainMode.STABILIZED, 0)
    AUTO_TAKEOFF = (MainMode.AUTO, AutoSubMode.TAKEOFF)
    AUTO_LOITER = (MainMode.AUTO, AutoSubMode.LOITER)
    AUTO_MISSION = (MainMode.AUTO, AutoSubMode.MISSION)
    AUTO_RTL = (MainMode.AUTO, AutoSubMode.RTL)
    AUTO_LAND = (MainMode.AUTO, AutoSubMode.LAND)

    @property
    def main_mode(self) -> int:
        return int(self.value[0])

    @property
    def sub_mode(self) -> int:
        return int(self.value[1])

    @property
    def custom_mode(self) -> int:
        return encode_custom_mode(self.main_mode, self.sub_mode)

    @property
    def needs_manual_control(self) -> bool:
        """Modes flown with sticks, POSCTL included (PX4's mode_requirements.cpp sets
        mode_req_manual_control for it); the emulator has no RC, so they cannot run armed."""
        return self in _STICK_MODES

    @property
    def prevents_arming(self) -> bool:
        """PX4's mode_req_prevent_arming: you cannot arm into Land or Return."""
        return self in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL)

    @property
    def is_auto(self) -> bool:
        return self.main_mode == MainMode.AUTO


_STICK_MODES = frozenset(
    {FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.POSCTL, FlightMode.ACRO, FlightMode.STABILIZED}
)
_BY_MAIN_SUB = {(m.main_mode, m.sub_mode): m for m in FlightMode}


def encode_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main/sub mode pair."""
    return (main_mode & 0xFF) << 16 | (sub_mode & 0xFF) << 24


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) out of HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_from_custom(custom_mode: int) -> FlightMode | None:
    """The FlightMode a custom_mode value encodes, None if PX4 has no such mode here."""
    return _BY_MAIN_SUB.get(decode_custom_mode(custom_mode))


class ModeRequest(Enum):
    """How Commander's DO_SET_MODE parser classifies a request."""

    MODE = "mode"
    UNSUPPORTED_AUTO = "unsupported_auto"  # PX4: "Unsupported auto mode" -> TEMPORARILY_REJECTED
    NO_CHANGE = "no_change"  # unknown main mode: PX4 acks ACCEPTED and changes nothing


def parse_set_mode(base_mode: int, main_mode: int, sub_mode: int) -> tuple[ModeRequest, FlightMode | None]:
    """Decode MAV_CMD_DO_SET_MODE params the way Commander::handle_command does.

    AUTO with sub_mode 0 means MISSION in PX4.  Without the custom-mode flag PX4
    falls back to base-mode bits; only the AUTO bit is honoured here.
    """
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        if base_mode & MAV_MODE_FLAG_AUTO_ENABLED:
            return ModeRequest.MODE, FlightMode.AUTO_MISSION
        return ModeRequest.NO_CHANGE, None
    if main_mode == MainMode.AUTO:
        if sub_mode == 0:
            return ModeRequest.MODE, FlightMode.AUTO_MISSION
        mode = _BY_MAIN_SUB.get((main_mode, sub_mode))
        return (ModeRequest.MODE, mode) if mode else (ModeRequest.UNSUPPORTED_AUTO, None)
    mode = _BY_MAIN_SUB.get((main_mode, 0))
    return (ModeRequest.MODE, mode) if mode else (ModeRequest.NO_CHANGE, None)


def heartbeat_base_mode(mode: FlightMode, armed: bool) -> int:
    """HEARTBEAT.base_mode: custom-mode flag always, armed bit, and the control flags
    PX4 derives from vehicle_control_mode (approximated per mode)."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    if mode in _STICK_MODES:
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if mode is not FlightMode.ACRO and mode is not FlightMode.MANUAL:
        flags |= MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode.is_auto:
        flags |= MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
    elif mode in (FlightMode.POSCTL, FlightMode.OFFBOARD):
        flags |= MAV_MODE_FLAG_GUIDED_ENABLED
    return flags
