"""Which COMMAND_LONG / COMMAND_INT parameters the emulator checks before acting.

PX4 answers every command it handles and casts its float parameters to integers without a
check (``(uint8_t)cmd.param2``, ``lroundf(cmd.param1)``), so a NaN or 1e38 there is
undefined behaviour in C.  The emulator refuses such a command with MAV_RESULT_DENIED
instead (the project's rule: every number that enters is checked), naming the parameter in
a STATUSTEXT.  Parameters MAVLink defines as "NaN: use the current/default value" (takeoff
yaw and position, reposition speed/yaw/position) are not in the table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["bad_params"]

M = mavlink2
_U8 = (0.0, 255.0)
_MSG_ID = (0.0, 16_777_215.0)
# command -> ((param index 0..6, lowest, highest), ...): finite and within bounds.
_CHECKS: dict[int, tuple[tuple[int, float, float], ...]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: ((0, -1e6, 1e6),),
    M.MAV_CMD_DO_SET_MODE: ((0, *_U8), (1, *_U8), (2, *_U8)),
    M.MAV_CMD_SET_MESSAGE_INTERVAL: ((0, *_MSG_ID), (1, -1e12, 1e12)),
    M.MAV_CMD_GET_MESSAGE_INTERVAL: ((0, *_MSG_ID),),
    M.MAV_CMD_REQUEST_MESSAGE: ((0, *_MSG_ID),),
    M.MAV_CMD_DO_REPOSITION: ((1, 0.0, 2.0**32),),
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: ((0, -1e6, 1e6),),
    M.MAV_CMD_DO_FLIGHTTERMINATION: ((0, -1e6, 1e6),),
    M.MAV_CMD_NAV_TAKEOFF: ((6, -1e6, 1e6),),  # NaN is fine (default altitude): only +-inf is not
}
_NAN_ALLOWED = {(M.MAV_CMD_NAV_TAKEOFF, 6)}


def bad_params(command: int, params: Sequence[float]) -> str | None:
    """Why command's parameters cannot be used, None if they can."""
    for index, low, high in _CHECKS.get(command, ()):
        value = params[index]
        if math.isnan(value) and (command, index) in _NAN_ALLOWED:
            continue
        if not math.isfinite(value) or not low <= value <= high:
            return f"cmd {command}: param{index + 1} {value:.3g} not usable"  # fits STATUSTEXT's 50
    return None
