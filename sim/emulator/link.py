"""One MAVLink-over-UDP endpoint of a vehicle: parsing, drop accounting, streams.

PX4 runs one mavlink instance per link, each with its own stream table
(``mavlink start -m onboard|normal``) and its own SET_MESSAGE_INTERVAL state;
this class is one such instance.  A link starts by sending to its configured
remote address and, like PX4's UDP receiver, locks onto the first peer that
sends it a valid message.  Replies to a request also go to the requester so a
second client on another port still gets its acks.

Bad input is counted by kind and logged at a limited rate; it never raises
out of the datagram callback.  A link can be silenced for a while (injected link loss, or
the vehicle rebooting): it then drops everything both ways and counts what it dropped.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, fields

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["NORMAL_RATES_HZ", "ONBOARD_RATES_HZ", "Addr", "DropCounters", "Link"]

Addr = tuple[str, int]
MessageHandler = Callable[["mavlink2.MAVLink_message", "Link", Addr], None]
MessageBuilder = Callable[[int], "mavlink2.MAVLink_message | None"]

MAX_DATAGRAM_BYTES = 16384
LOG_INTERVAL_S = 5.0

_M = mavlink2
# mavlink_main.cpp, MAVLINK_MODE_ONBOARD (what SITL's API/offboard link runs).
ONBOARD_RATES_HZ: dict[int, float] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _M.MAVLINK_MSG_ID_TIMESYNC: 10.0,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    _M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    _M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    _M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    _M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    _M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: 10.0,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    _M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    _M.MAVLINK_MSG_ID_VFR_HUD: 10.0,
}
# mavlink_main.cpp, MAVLINK_MODE_NORMAL (SITL's GCS link).
NORMAL_RATES_HZ: dict[int, float] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    _M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    _M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 1.5,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    _M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
}


@dataclass
class DropCounters:
    """What a link threw away, by reason."""

    bad_crc: int = 0
    bad_length: int = 0
    bad_data: int = 0
    truncated: int = 0
    oversize: int = 0
    unknown_id: int = 0
    mavlink1: int = 0
    other_system: int = 0
    handler_error: int = 0

    @property
    def total(self) -> int:
        return sum(getattr(self, f.name) for f in fields(self))

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class _Stream:
    __slots__ = ("msg_id", "interval_s", "next_due_s")

    def __init__(self, msg_id: int, interval_s: float, next_due_s: float) -> None:
        self.msg_id = msg_id
        self.interval_s = interval_s
        self.next_due_s = next_due_s


class Link(asyncio.DatagramProtocol):
    """A UDP MAVLink endpoint with PX4-style stream scheduling."""

    def __init__(
        self,
        name: str,
        sysid: int,
        compid: int,
        remote: Addr,
        default_rates_hz: dict[int, float],
        handler: MessageHandler,
        log: logging.Logger,
    ) -> None:
        self.name = name
        self.sysid = sysid
        self.partner: Addr = remote
        self.partner_locked = False
        self.drops = DropCounters()
        self.received = 0
        self.sent = 0
        self.lost_in = 0  # arrived while the link was silenced (not bad input: not in drops)
        self.lost_out = 0  # not sent because the link was silenced
        self._remote = remote
        self._down_until_s = 0.0
        self._default_rates_hz = dict(default_rates_hz)
        self._streams: dict[int, _Stream] = {}
        self._handler = handler
        self._log = log
        self._transport: asyncio.DatagramTransport | None = None
        self._mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._mav.robust_parsing = True
        self._next_drop_log_s = 0.0
        self._logged_drops = 0
        self._reset_streams()

    def _reset_streams(self) -> None:
        self._streams = {msg_id: _Stream(msg_id, 1.0 / rate_hz, 0.0)
                         for msg_id, rate_hz in self._default_rates_hz.items()}
        self._next_due_s = 0.0

    def reset(self) -> None:
        """What a PX4 reboot does to a mavlink instance: default streams, no partner, seq 0."""
        self._reset_streams()
        self.partner, self.partner_locked = self._remote, False
        self._mav.seq = 0

    def silence(self, duration_s: float) -> None:
        """Drop all traffic, both ways, for duration_s from now (wall clock, as UDP is)."""
        self._down_until_s = max(self._down_until_s, time.monotonic() + duration_s)

    @property
    def is_down(self) -> bool:
        return time.monotonic() < self._down_until_s

    # ---- lifecycle -------------------------------------------------------
    async def open(self, bind_host: str, bind_port: int) -> None:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=(bind_host, bind_port))

    @property
    def local_port(self) -> int | None:
        if self._transport is None:
            return None
        return int(self._transport.get_extra_info("sockname")[1])

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = transport  # type: ignore[assignment]

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def error_received(self, exc: Exception) -> None:
        # ICMP port-unreachable when nobody listens at the remote: normal for UDP.
        pass

    # ---- sending ---------------------------------------------------------
    def send(self, msg: mavlink2.MAVLink_message, also_to: Addr | None = None) -> None:
        """Send to the partner, and also to also_to when that is someone else."""
        if self._transport is None:
            return
        if self.is_down:
            self.lost_out += 1
            return
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self._transport.sendto(buf, self.partner)
        if also_to is not None and also_to != self.partner:
            self._transport.sendto(buf, also_to)
        self.sent += 1

    def send_raw(self, buf: bytes) -> None:
        """Pass on a message as it came (another component's: its ids and sequence kept), as
        PX4's ``Mavlink::pass_message`` does for forwarded messages."""
        if self._transport is None:
            return
        if self.is_down:
            self.lost_out += 1
            return
        self._transport.sendto(bytes(buf), self.partner)
        self.sent += 1

    def service(self, now_s: float, build: MessageBuilder) -> None:
        """Send every stream that is due at now_s (called at the physics rate, 250 Hz, and
        most calls find nothing due: they return on the soonest due time alone)."""
        if now_s < self._next_due_s or self._transport is None or self.is_down:
            return
        for s in self._streams.values():
            if now_s >= s.next_due_s:
                s.next_due_s += s.interval_s
                if s.next_due_s < now_s:
                    s.next_due_s = now_s + s.interval_s
                msg = build(s.msg_id)
                if msg is not None:
                    self.send(msg)
        self._next_due_s = min((s.next_due_s for s in self._streams.values()), default=math.inf)

    def set_message_interval(self, msg_id: int, interval_us: float, now_s: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, >0 interval in us."""
        if interval_us < 0 or (interval_us == 0 and msg_id not in self._default_rates_hz):
            self._streams.pop(msg_id, None)
            return
        interval_s = 1.0 / self._default_rates_hz[msg_id] if interval_us == 0 else interval_us / 1e6
        self._streams[msg_id] = _Stream(msg_id, interval_s, now_s)
        self._next_due_s = min(self._next_due_s, now_s)

    def message_interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL.interval_us: -1 when the stream is off."""
        s = self._streams.get(msg_id)
        return int(round(s.interval_s * 1e6)) if s else -1

    # ---- receiving -------------------------------------------------------
    def datagram_received(self, data: bytes, addr: Addr) -> None:  # type: ignore[override]
        if self.is_down:
            self.lost_in += 1
            return
        if len(data) > MAX_DATAGRAM_BYTES:
            self.drops.oversize += 1
            self._log_drops()
            return
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink can still raise on exotic input
            msgs = []
            self.drops.bad_data += 1
        if self._mav.buf_len() > 0:
            # UDP MAVLink never splits a frame across datagrams: whatever is left is a
            # truncated frame, and keeping it would swallow the start of the next datagram.
            self.drops.truncated += 1
            self._reset_parser()
        for msg in msgs:
            self._dispatch(msg, addr)
        if self.drops.total != self._logged_drops:
            self._log_drops()

    def _reset_parser(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2

    def _dispatch(self, msg: mavlink2.MAVLink_message, addr: Addr) -> None:
        if isinstance(msg, mavlink2.MAVLink_bad_data):
            reason = str(getattr(msg, "reason", ""))
            if "CRC" in reason:
                self.drops.bad_crc += 1
            elif "length" in reason:
                self.drops.bad_length += 1
            else:
                self.drops.bad_data += 1
            return
        if isinstance(msg, mavlink2.MAVLink_unknown):
            self.drops.unknown_id += 1
            return
        if msg.get_msgbuf()[0] == mavlink2.PROTOCOL_MARKER_V1:
            self.drops.mavlink1 += 1
            return
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            self.drops.other_system += 1
            return
        self.received += 1
        if not self.partner_locked:
            self.partner = addr
            self.partner_locked = True
            self._log.info("%s: partner %s:%d", self.name, addr[0], addr[1])
        try:
            self._handler(msg, self, addr)
        except Exception:
            self.drops.handler_error += 1
            self._log.exception("%s: error handling %s", self.name, msg.get_type())

    def _log_drops(self) -> None:
        now = time.monotonic()
        if now < self._next_drop_log_s:
            return
        self._next_drop_log_s = now + LOG_INTERVAL_S
        self._logged_drops = self.drops.total
        counts = {k: v for k, v in self.drops.as_dict().items() if v}
        self._log.warning("%s: dropped input so far: %s", self.name, counts)
