"""The one place that reaches past MAVSDK-Python's public asyncio API.

MAVSDK 4's asyncio wrappers (``MavlinkDirectAsync``, ``OffboardAsync``) hand every call to a
thread of the default executor and turn every subscription into an asyncio queue. Two of the
link's paths cannot afford that:

- LOCAL_POSITION_NED, SYSTEM_TIME, TIMESYNC and ADSB_VEHICLE are taken straight on MAVSDK's own
  thread (the wrapper would wake the loop for every sample only to queue it, while the control
  loop reads just the newest);
- the trajectory setpoint is sent from the loop (20 a second per vehicle; MAVSDK only queues
  the message and waits for no ack, so the executor's future and two thread wakes are waste).

Both need the wrapper's own blocking plugin, which MAVSDK keeps in the private attribute
``_plugin`` (built in the wrapper's ``__init__`` from ``system._system``). The wrapper's plugin
and not a second one: a second Offboard plugin would keep, and resend at 20 Hz, a setpoint of its
own. Every access to that private attribute is here, so a MAVSDK release that renames or
reshapes it breaks one module, and ``tests/companion/test_mavsdk_compat.py`` names the MAVSDK
version and the missing piece instead of a flight failing on an ``AttributeError``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mavsdk
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import (
    AccelerationNed,
    OffboardAsync,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.offboard import Offboard

__all__ = [
    "MAVSDK_VERSION",
    "MavsdkPrivateApiChanged",
    "MessageCallback",
    "direct_plugin",
    "offboard_plugin",
    "set_position_velocity_acceleration_ned",
    "subscribe_message",
    "unsubscribe_message",
]

#: The installed MAVSDK-Python's version, named in every error about its private API.
MAVSDK_VERSION: str = getattr(mavsdk, "__version__", "unknown")

#: What MAVSDK calls on its own thread for each message: ``(message, user_data)``.
MessageCallback = Callable[[MavlinkMessage, Any], None]


class MavsdkPrivateApiChanged(RuntimeError):
    """The installed MAVSDK no longer has a private piece this module relies on."""


def _sync_plugin(wrapper: object, expected: type) -> Any:
    """The blocking plugin an asyncio wrapper keeps in ``_plugin``, checked to be one."""
    plugin = getattr(wrapper, "_plugin", None)
    if not isinstance(plugin, expected):
        raise MavsdkPrivateApiChanged(
            f"MAVSDK {MAVSDK_VERSION}: {type(wrapper).__name__} keeps no {expected.__name__} in "
            f"'_plugin' (found {type(plugin).__name__}); update companion/mavsdk_compat.py for "
            f"this MAVSDK, or install the version pyproject.toml names")
    return plugin


def direct_plugin(direct: MavlinkDirectAsync) -> MavlinkDirect:
    """The blocking ``MavlinkDirect`` behind the link's ``direct`` wrapper: its
    ``subscribe_message`` calls back on MAVSDK's thread, its ``send_message`` returns at once.
    :class:`companion.traffic.AdsbReceiver`, :class:`companion.vehicleclock.VehicleClock` and
    :class:`companion.gcsreport.MavsdkSender` are handed this."""
    plugin: MavlinkDirect = _sync_plugin(direct, MavlinkDirect)
    return plugin


def offboard_plugin(offboard: OffboardAsync) -> Offboard:
    """The blocking ``Offboard`` behind the link's ``offboard`` wrapper (the same plugin whose
    setpoint MAVSDK resends at 20 Hz)."""
    plugin: Offboard = _sync_plugin(offboard, Offboard)
    return plugin


def subscribe_message(direct: MavlinkDirectAsync, name: str, callback: MessageCallback) -> object:
    """Subscribe ``callback`` to the MAVLink message ``name`` on MAVSDK's own thread; the
    handle is for :func:`unsubscribe_message`."""
    handle: object = direct_plugin(direct).subscribe_message(name, callback)
    return handle


def unsubscribe_message(direct: MavlinkDirectAsync, handle: object) -> None:
    """Undo :func:`subscribe_message` (MAVSDK makes it a no-op once the plugin is destroyed)."""
    direct_plugin(direct).unsubscribe_message(handle)


def set_position_velocity_acceleration_ned(offboard: OffboardAsync, position: PositionNedYaw,
                                           velocity: VelocityNedYaw,
                                           acceleration: AccelerationNed) -> None:
    """Queue one trajectory setpoint on the wrapper's own Offboard plugin, from the caller's
    thread. Raises ``OffboardError`` (a ``MavsdkError``) as the wrapper would."""
    offboard_plugin(offboard).set_position_velocity_acceleration_ned(position, velocity,
                                                                     acceleration)
