"""Which received messages a vehicle passes on to its other links, as PX4 does.

PX4 SITL starts its links with forwarding on (``mavlink start ... -f``, px4-rc.mavlink), and
``Mavlink::forward_message`` passes every message not addressed to PX4 itself to the other
forwarding links, as it came (source ids and sequence kept). Measured on PX4 SITL
v1.17.0-alpha1 (benchmarks/px4_clock_and_forwarding.py): STATUSTEXT and COLLISION sent to the
onboard port by a component 1/191 reach the GCS port with ids 1/191 (and from MAVSDK's
``mavlink_direct``, with MAVSDK's 245/190); MAVSDK's HEARTBEAT and PING reach it too; MAVSDK's
TIMESYNC (addressed to PX4) does not, a pymavlink component's (broadcast) does. The emulator
forwards broadcast messages (no target, or target system 0) but TIMESYNC, whose target fields
its pymavlink dialect does not have (so it cannot tell MAVSDK's from a broadcast one); one
addressed to another system never reaches the handler (the link drops it, as counted in
``other_system``), where PX4 would forward it. PX4 passed on only 4-7 of 10 messages sent at
10 Hz in bursts of three; the emulator passes on all.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["forwarded"]

_NOT_FORWARDED = frozenset({mavlink2.MAVLINK_MSG_ID_TIMESYNC})


def forwarded(msg: mavlink2.MAVLink_message, own_sysid: int) -> bool:
    """Whether ``msg``, received on one link of vehicle ``own_sysid``, goes out on the others."""
    if msg.get_msgId() in _NOT_FORWARDED:
        return False
    if msg.get_srcSystem() == own_sysid and msg.get_srcComponent() == 1:
        return False  # our own, looped back
    return getattr(msg, "target_system", 0) == 0
