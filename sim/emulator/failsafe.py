"""PX4's failsafe decisions the emulator models, as pure functions (no I/O, no state).

From PX4's commander/failsafe/failsafe.cpp and battery.cpp: the battery warning level from
the remaining charge (BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR), the action COM_LOW_BAT_ACT
asks for at each level (fromBatteryWarningActParam), and the action COM_OBL_RC_ACT asks for
when the offboard signal is lost (fromOffboardLossActParam, with RC-only choices ending in
Return because the emulator has no RC).
"""

from __future__ import annotations

from .modes import FlightMode
from .params import Params

__all__ = [
    "BATTERY_WARNING_CRITICAL", "BATTERY_WARNING_EMERGENCY", "BATTERY_WARNING_LOW", "BATTERY_WARNING_NONE",
    "DISARM", "TERMINATE", "Action", "battery_warning", "low_battery_action", "offboard_loss_action",
]

# battery_status_s::BATTERY_WARNING_*
BATTERY_WARNING_NONE, BATTERY_WARNING_LOW, BATTERY_WARNING_CRITICAL, BATTERY_WARNING_EMERGENCY = 0, 1, 2, 3
DISARM, TERMINATE = "disarm", "terminate"
Action = FlightMode | str  # a mode to switch to, or DISARM / TERMINATE

_BATTERY_LEVEL_NAMES = {BATTERY_WARNING_LOW: "low", BATTERY_WARNING_CRITICAL: "critical",
                        BATTERY_WARNING_EMERGENCY: "emergency"}


def battery_warning(remaining: float, params: Params) -> int:
    """battery_status_s::warning for a remaining charge in [0, 1] (Battery::determineWarning)."""
    if remaining < params["BAT_EMERGEN_THR"]:
        return BATTERY_WARNING_EMERGENCY
    if remaining < params["BAT_CRIT_THR"]:
        return BATTERY_WARNING_CRITICAL
    if remaining < params["BAT_LOW_THR"]:
        return BATTERY_WARNING_LOW
    return BATTERY_WARNING_NONE


def battery_level_name(warning: int) -> str:
    return _BATTERY_LEVEL_NAMES.get(warning, "ok")


def low_battery_action(com_low_bat_act: int, warning: int) -> FlightMode | None:
    """fromBatteryWarningActParam: None is "warn only".  COM_LOW_BAT_ACT: 0 Warning,
    1 Return, 2 Land, 3 Return at critical and Land at emergency."""
    if warning == BATTERY_WARNING_CRITICAL:
        return {1: FlightMode.AUTO_RTL, 2: FlightMode.AUTO_LAND, 3: FlightMode.AUTO_RTL}.get(com_low_bat_act)
    if warning == BATTERY_WARNING_EMERGENCY:
        return {1: FlightMode.AUTO_RTL, 2: FlightMode.AUTO_LAND, 3: FlightMode.AUTO_LAND}.get(com_low_bat_act)
    return None


def offboard_loss_action(com_obl_rc_act: int) -> Action:
    """COM_OBL_RC_ACT; Position/Altitude/Stabilized need RC, so PX4's chain ends in Return."""
    return {
        3: FlightMode.AUTO_RTL, 4: FlightMode.AUTO_LAND, 5: FlightMode.AUTO_LOITER, 6: TERMINATE, 7: DISARM,
    }.get(com_obl_rc_act, FlightMode.AUTO_RTL)
