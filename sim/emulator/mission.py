"""PX4's mission protocol (mavlink_mission.cpp), for the mission, geofence and rally plan types.

Why a copy of PX4's rules and not a generic MAVLink mission server: ground stations and
MAVSDK's ``mission_raw`` are written against PX4's answers, including its quirks, and the
emulator is the stand-in for PX4. What is stored is what PX4's dataman would store (a
``mission_item_s`` or ``mission_fence_point_s``), so a download returns what PX4 returns, not
what was sent: e.g. a waypoint's param3 comes back 0 and its yaw -90 as 270.

The split follows PX4: the stored plans, their CRC-32 ids and the current item are one per
vehicle (:class:`MissionStore`, static members in PX4), while each MAVLink link runs its own
transfer state machine (:class:`MissionManager`, one ``MavlinkMissionManager`` per mavlink
instance), and only one upload at a time may run on all links together.

Rules, all from mavlink_mission.cpp and measured on PX4 SITL v1.17.0-alpha1 (see README.md):

- Upload: MISSION_COUNT -> MISSION_REQUEST_INT for each seq -> MISSION_ITEM_INT -> MISSION_ACK
  ACCEPTED with the plan's CRC-32 as opaque_id. A count above the plan type's capacity
  (mission 10000, fence 64, rally 32) is NO_SPACE; a count of 0 clears the plan. An item out
  of sequence is ignored (no answer) and the expected one is requested again; the request is
  repeated every 250 ms; after 5 s without input the transfer is dropped ("Operation
  timeout"). A bad item ends the transfer with UNSUPPORTED_FRAME, UNSUPPORTED, INVALID_PARAM1
  or ERROR and keeps the old plan.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_ITEM_INT,
  ended by the client's MISSION_ACK; a request for any seq but the next or the last one is
  ERROR.
- MISSION_CLEAR_ALL (types 0, 1, 2 or 255 for all) -> ACCEPTED; MISSION_SET_CURRENT sets the
  current item if it is in the mission (no answer but MISSION_CURRENT).
- MISSION_CURRENT: every second on each link, and at once when the current item changes;
  total is 65535 for an empty mission.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["FENCE", "MAX_COUNT", "MISSION", "MISSION_CURRENT_INTERVAL_S", "PROTOCOL_TIMEOUT_S",
           "RALLY", "RETRY_S", "MissionItem", "MissionManager", "MissionStore", "mission_crc32"]

M = mavlink2
Message = mavlink2.MAVLink_message
Send = Callable[[Message], None]
Text = Callable[[int, str], None]

MISSION, FENCE, RALLY = M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY
ALL_TYPES = 255  # MAV_MISSION_TYPE_ALL, for MISSION_CLEAR_ALL
#: Capacity per plan type, measured on PX4 SITL (COUNT n+1 is NO_SPACE; dataman's limits).
MAX_COUNT = {MISSION: 10000, FENCE: 64, RALLY: 32}
RETRY_S = 0.25  # a MISSION_REQUEST is repeated after this (measured 0.22-0.30 s on PX4 SITL)
PROTOCOL_TIMEOUT_S = 5.0  # MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT
MISSION_CURRENT_INTERVAL_S = 1.0
_IDLE, _SENDLIST, _GETLIST = "idle", "sendlist", "getlist"
_MISSION_COMPONENTS = (0, 1, M.MAV_COMP_ID_MISSIONPLANNER)
# MISSION_STATE and MISSION_CURRENT.mission_mode (common.xml)
_STATE_NO_MISSION, _STATE_NOT_STARTED = 1, 2
_MODE_SUSPENDED = 2

_GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT}
_GLOBAL_INT_FRAMES = {M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_RELATIVE_FRAMES = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_POLYGONS = {M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION}
_CIRCLES = {M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION}
_NOT_IN_MISSION = _POLYGONS | _CIRCLES | {M.MAV_CMD_NAV_RALLY_POINT}
# parse_mavlink_mission_item: the commands PX4 takes with a global position ...
_GLOBAL_COMMANDS = {
    M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LOITER_TO_ALT, M.MAV_CMD_NAV_ROI, M.MAV_CMD_DO_SET_ROI,
    M.MAV_CMD_DO_SET_ROI_LOCATION, M.MAV_CMD_NAV_VTOL_TAKEOFF, M.MAV_CMD_NAV_VTOL_LAND,
    M.MAV_CMD_CONDITION_GATE, M.MAV_CMD_NAV_FENCE_RETURN_POINT, M.MAV_CMD_NAV_RALLY_POINT,
} | _POLYGONS | _CIRCLES
# ... and without one (MAV_FRAME_MISSION).
_MISSION_FRAME_COMMANDS = {
    M.MAV_CMD_DO_JUMP, M.MAV_CMD_NAV_ROI, M.MAV_CMD_DO_SET_ROI, M.MAV_CMD_DO_WINCH, M.MAV_CMD_DO_GRIPPER,
    M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_SET_HOME, M.MAV_CMD_DO_LAND_START, M.MAV_CMD_DO_TRIGGER_CONTROL,
    M.MAV_CMD_DO_DIGICAM_CONTROL, M.MAV_CMD_DO_MOUNT_CONFIGURE, M.MAV_CMD_DO_MOUNT_CONTROL,
    M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, M.MAV_CMD_SET_CAMERA_FOCUS, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    M.MAV_CMD_IMAGE_START_CAPTURE, M.MAV_CMD_IMAGE_STOP_CAPTURE, M.MAV_CMD_VIDEO_START_CAPTURE,
    M.MAV_CMD_VIDEO_STOP_CAPTURE, M.MAV_CMD_DO_CONTROL_VIDEO, M.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
    M.MAV_CMD_OBLIQUE_SURVEY, M.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL, M.MAV_CMD_SET_CAMERA_MODE,
    M.MAV_CMD_SET_CAMERA_SOURCE, M.MAV_CMD_DO_VTOL_TRANSITION, M.MAV_CMD_NAV_DELAY,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET, M.MAV_CMD_DO_SET_ROI_NONE,
    M.MAV_CMD_CONDITION_DELAY, M.MAV_CMD_CONDITION_DISTANCE, M.MAV_CMD_DO_SET_ACTUATOR,
}
_ROI_ANY_FRAME = {M.MAV_CMD_NAV_ROI, M.MAV_CMD_DO_SET_ROI}
_CRC_ITEM_INT = struct.Struct("<BHB4fiif")
_CRC_ITEM_FLOAT = struct.Struct("<BHB4ffff")
_F32 = struct.Struct("<f")


def _f32(x: float) -> float:
    """x as the float32 PX4 keeps it in."""
    try:
        return _F32.unpack(_F32.pack(x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)


def _c_int(x: float) -> int:
    """A C cast of a float to an integer; NaN and infinities (undefined in C) give 0, so bad
    input from the network can never raise here."""
    return int(x) if math.isfinite(x) else 0


def _int32(x: float) -> int:
    """round() into MISSION_ITEM_INT's int32 x/y: NaN gives 0, out of range is clamped, so a
    value a float client sent can always be packed again."""
    return min(max(round(x), -2**31), 2**31 - 1) if math.isfinite(x) else 0


def _yaw_deg(param_deg: float) -> float:
    """math::degrees(wrap_2pi(math::radians(p))): yaw as PX4 gives it back (0-360, NaN kept)."""
    if not math.isfinite(param_deg):
        return param_deg
    return _f32(math.degrees(math.radians(param_deg) % (2.0 * math.pi)))


def _crc_part(data: bytes, crc: int) -> int:
    """PX4's crc32part: the IEEE table without zlib's pre- and post-inversion."""
    return ~zlib.crc32(data, ~crc & 0xFFFFFFFF) & 0xFFFFFFFF


@dataclass(frozen=True)
class MissionItem:
    """One stored item, in the form PX4 downloads it: params as formatted by
    format_mavlink_mission_item; lat/lon in degrees for a global item, x/y raw otherwise."""

    command: int
    is_global: bool
    relative_alt: bool
    autocontinue: int
    params: tuple[float, float, float, float]
    x: float  # latitude in degrees (global), else MISSION_ITEM_INT's x as PX4 keeps it
    y: float
    z: float


def mission_crc32(items: Iterable[tuple[int, int, int, tuple[float, ...], int, int, float]],
                  int_mode: bool = True) -> int:
    """PX4's plan id (crc32_for_mission_item folded over the items as received): each item is
    (frame, command, autocontinue, (param1..4), x, y, z)."""
    crc = 0
    packer = _CRC_ITEM_INT if int_mode else _CRC_ITEM_FLOAT
    for frame, command, autocontinue, params, x, y, z in items:
        crc = _crc_part(packer.pack(frame, command, autocontinue, *params, x, y, z), crc)
    return crc


@dataclass
class MissionStore:
    """One vehicle's stored plans (PX4's dataman and MavlinkMissionManager's static state)."""

    plans: dict[int, list[MissionItem]] = field(default_factory=lambda: {MISSION: [], FENCE: [], RALLY: []})
    ids: dict[int, int] = field(default_factory=lambda: {MISSION: 0, FENCE: 0, RALLY: 0})
    current_seq: int = 0
    transfer_in_progress: bool = False
    #: Counts every change of a stored plan (upload or clear), for a navigator to notice one.
    version: int = 0

    def replace(self, mission_type: int, items: list[MissionItem], crc: int, current_seq: int = 0) -> None:
        self.plans[mission_type], self.ids[mission_type] = items, crc
        if mission_type == MISSION:
            self.current_seq = current_seq
        self.version += 1

    def clear(self, mission_type: int) -> None:
        for t in (MISSION, FENCE, RALLY) if mission_type == ALL_TYPES else (mission_type,):
            self.replace(t, [], 0)


class _MissionAck(mavlink2.MAVLink_mission_ack_message):
    """MISSION_ACK with its opaque_id extension, which PX4 fills and pymavlink 2.4 lacks."""

    def __init__(self, target_system: int, target_component: int, result: int, mission_type: int,
                 opaque_id: int) -> None:
        super().__init__(target_system, target_component, result, mission_type)
        self._opaque = opaque_id

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<BBBBI", self.target_system, self.target_component, self.type,
                              self.mission_type, self._opaque)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


class _MissionCount(mavlink2.MAVLink_mission_count_message):
    def __init__(self, target_system: int, target_component: int, count: int, mission_type: int,
                 opaque_id: int) -> None:
        super().__init__(target_system, target_component, count, mission_type)
        self._opaque = opaque_id

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<HBBBI", self.count, self.target_system, self.target_component,
                              self.mission_type, self._opaque)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


class _MissionCurrent(mavlink2.MAVLink_mission_current_message):
    """MISSION_CURRENT with mission_id, fence_id and rally_points_id (the plans' CRC-32s)."""

    def __init__(self, seq: int, total: int, state: int, ids: tuple[int, int, int]) -> None:
        super().__init__(seq, total, state, _MODE_SUSPENDED)
        self._ids = ids

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<HHBBIII", self.seq, self.total, self.mission_state, self.mission_mode,
                              *self._ids)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


class MissionManager:
    """The mission protocol on one link (PX4's MavlinkMissionManager of one mavlink instance).

    handle() takes each mission message, service() runs the retries, the timeout and the
    MISSION_CURRENT stream. send(msg) goes out on this link; text(severity, text) gets PX4's
    complaints ("Operation timeout", "IGN MISSION_ITEM: Invalid item"): PX4 SITL sent them as
    STATUSTEXT to MAVProxy on its GCS link and none to a pymavlink client of its onboard link
    (measured), so the vehicle logs them and sends them on its GCS link only. Cheap when idle:
    service() is three comparisons.
    """

    def __init__(self, store: MissionStore, sysid: int, send: Send, text: Text) -> None:
        self.store, self.sysid, self._send, self._text = store, sysid, send, text
        self.state = _IDLE
        self.mission_type = MISSION
        self._int_mode = True
        self._partner = (0, 0)
        self._seq = 0  # the next seq to request (upload) or to be asked for (download)
        self._count = 0
        self._items: list[MissionItem] = []
        self._crc = 0
        self._current_in_transfer = -1
        self._last_recv_s = 0.0
        self._last_sent_s = 0.0
        self._next_current_s = 0.0
        self._sent_current_seq = store.current_seq

    # ---- messages out -------------------------------------------------------------------
    def _ack(self, to: tuple[int, int], result: int, opaque_id: int = 0) -> None:
        self._send(_MissionAck(to[0], to[1], result, self.mission_type, opaque_id))

    def _request(self, now_s: float) -> None:
        self._last_sent_s = now_s
        sysid, compid = self._partner
        if self._int_mode:
            self._send(M.MAVLink_mission_request_int_message(sysid, compid, self._seq, self.mission_type))
        else:
            self._send(M.MAVLink_mission_request_message(sysid, compid, self._seq, self.mission_type))

    def mission_current(self) -> Message:
        store = self.store
        count = len(store.plans[MISSION])
        return _MissionCurrent(store.current_seq, count if count else 0xFFFF,
                               _STATE_NOT_STARTED if count else _STATE_NO_MISSION,
                               (store.ids[MISSION], store.ids[FENCE], store.ids[RALLY]))

    # ---- the periodic part ----------------------------------------------------------------
    def service(self, now_s: float) -> None:
        """MISSION_CURRENT once a second and on a change; request retries and the timeout."""
        if self.state == _IDLE and now_s < self._next_current_s and \
                self.store.current_seq == self._sent_current_seq:
            return
        if self.store.current_seq != self._sent_current_seq or now_s >= self._next_current_s:
            self._sent_current_seq = self.store.current_seq
            self._next_current_s = now_s + MISSION_CURRENT_INTERVAL_S
            self._send(self.mission_current())
        if self.state == _IDLE:
            return
        if self.state == _GETLIST and now_s - self._last_sent_s > RETRY_S:
            self._request(now_s)
        elif now_s - self._last_recv_s > PROTOCOL_TIMEOUT_S:
            self._text(M.MAV_SEVERITY_CRITICAL, "Operation timeout")
            self.state = _IDLE
            self.store.transfer_in_progress = False

    # ---- messages in ----------------------------------------------------------------------
    def handle(self, msg: Message, now_s: float) -> None:
        if msg.target_system != self.sysid or msg.target_component not in _MISSION_COMPONENTS:
            return  # CHECK_SYSID_COMPID_MISSION
        handler = self._HANDLERS.get(msg.get_msgId())
        if handler is not None:
            handler(self, msg, (msg.get_srcSystem(), msg.get_srcComponent()), now_s)

    def _on_ack(self, msg: Message, src: tuple[int, int], now_s: float) -> None:
        if src != self._partner:
            self._text(M.MAV_SEVERITY_CRITICAL, "REJ. WP CMD: partner id mismatch")
            return
        if self.state == _SENDLIST and msg.mission_type == self.mission_type:
            self._last_recv_s = now_s
            self.state = _IDLE
        elif self.state == _GETLIST:
            if msg.type == M.MAV_MISSION_UNSUPPORTED:  # the client wants the other item encoding
                self._int_mode = not self._int_mode
                self._request(now_s)
            elif msg.type == M.MAV_MISSION_OPERATION_CANCELLED:
                self.state = _IDLE
                self.store.transfer_in_progress = False

    def _on_set_current(self, msg: Message, src: tuple[int, int], now_s: float) -> None:
        if self.state != _IDLE:
            self._text(M.MAV_SEVERITY_CRITICAL, "WPM: IGN WP CURR CMD: Busy")
            return
        self._last_recv_s = now_s
        if msg.seq < len(self.store.plans[MISSION]):
            self.store.current_seq = msg.seq
        else:
            self._text(M.MAV_SEVERITY_CRITICAL, "WPM: WP CURR CMD: Not in list")

    def _on_request_list(self, msg: Message, src: tuple[int, int], now_s: float) -> None:
        if self._seq == len(self.store.plans.get(self.mission_type, ())):
            self.state = _IDLE  # all sent before: a new list request may start without the ACK
        same = self.state == _SENDLIST and msg.mission_type == self.mission_type and src == self._partner
        if self.state != _IDLE and not same:
            self._text(M.MAV_SEVERITY_INFO, "Mission download request ignored, already active")
            return
        if msg.mission_type not in self.store.plans:
            return  # PX4 would read an out-of-range counter; nothing sensible to answer
        self._last_recv_s = now_s
        self.state, self.mission_type = _SENDLIST, msg.mission_type
        self._seq, self._count, self._partner = 0, len(self.store.plans[msg.mission_type]), src
        self._last_sent_s = now_s
        self._send(_MissionCount(src[0], src[1], self._count, self.mission_type,
                                 self.store.ids[self.mission_type]))

    def _on_request(self, msg: Message, src: tuple[int, int], now_s: float) -> None:
        self._int_mode = msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_REQUEST_INT
        if src != self._partner:
            self._text(M.MAV_SEVERITY_CRITICAL, "WPM: REJ. CMD: partner id mismatch")
            return
        if self.state == _IDLE:
            return  # PX4 ignores it silently (some OSDs send stray requests)
        if self.state != _SENDLIST:
            self._text(M.MAV_SEVERITY_CRITICAL, "WPM: REJ. CMD: Busy")
            return
        if msg.mission_type != self.mission_type:
            return
        self._last_recv_s = now_s
        items = self.store.plans[self.mission_type]
        if msg.seq == self._seq and self._seq < self._count:
            self._seq += 1
        elif msg.seq != self._seq - 1 or msg.seq >= len(items):
            self.state = _IDLE
            self._ack(self._partner, M.MAV_MISSION_ERROR)
            self._text(M.MAV_SEVERITY_CRITICAL, "WPM: REJ. CMD: Req. WP was unexpected")
            return
        self._last_sent_s = now_s
        self._send(self._format(items[msg.seq], msg.seq))

    def _on_count(self, msg: Message, src: tuple[int, int], now_s: float) -> None:
        if self.state == _GETLIST:
            self._last_recv_s = now_s
            if src != self._partner:
                self._ack(src, M.MAV_MISSION_ERROR)
            elif self._seq == 0:
                self._request(now_s)  # our first request was lost: ask again
            else:
                self._text(M.MAV_SEVERITY_CRITICAL, "WPM: REJ. CMD: Busy")
                self._ack(self._partner, M.MAV_MISSION_ERROR)
            return
        if self.state != _IDLE:
            self._text(M.MAV_SEVERITY_CRITICAL, "WPM: IGN MISSION_COUNT: Busy")
            self._ack(src, M.MAV_MISSION_ERROR)
            return
        self._last_recv_s = now_s
        if self.store.transfer_in_progress:  # an upload on another link
            self._ack(src, M.MAV_MISSION_ERROR)
            return
        self._partner, self.mission_type = src, msg.mission_type
        if msg.count > MAX_COUNT.get(msg.mission_type, 0):  # an unknown type has no room
            self._ack(src, M.MAV_MISSION_NO_SPACE)
            return
        if msg.count == 0 and msg.mission_type not in MAX_COUNT:
            self._ack(src, M.MAV_MISSION_ACCEPTED)
            return
        if msg.count > MAX_COUNT[msg.mission_type]:
            self._ack(src, M.MAV_MISSION_NO_SPACE)
            return
        if msg.count == 0:
            self.store.clear(msg.mission_type)
            self._ack(src, M.MAV_MISSION_ACCEPTED)
            return
        self.store.transfer_in_progress = True
        self.state, self._seq, self._count = _GETLIST, 0, msg.count
        self._items, self._crc, self._current_in_transfer = [], 0, -1
        self._request(now_s)

    def _on_item(self, msg: Message, src: tuple[int, int], now_s: float) -> None:
        self._int_mode = msg.get_msgId() == M.MAVLINK_MSG_ID_MISSION_ITEM_INT
        if src != self._partner:
            self._text(M.MAV_SEVERITY_CRITICAL, "REJ. MIS ITEM: partner id mismatch")
            return
        if msg.mission_type != self.mission_type:
            self._ack(self._partner, M.MAV_MISSION_ERROR)
            return
        if self.state == _IDLE:
            if self._seq == msg.seq + 1:  # the last item again: our ACK was lost
                self._ack(self._partner, M.MAV_MISSION_ACCEPTED, self._crc)
            else:
                self._text(M.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: No transfer")
                self._ack(self._partner, M.MAV_MISSION_ERROR)
            return
        if self.state != _GETLIST:
            self._text(M.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: Busy")
            self._ack(self._partner, M.MAV_MISSION_ERROR)
            return
        self._last_recv_s = now_s
        if msg.seq != self._seq:
            return  # out of sequence: ignored; the retry asks for the expected one again
        item, result = self._parse(msg)
        if item is None:
            self._text(M.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: Invalid item")
            self._abort(result)
            return
        if self.mission_type == MISSION and item.command in _NOT_IN_MISSION:
            self._abort(M.MAV_MISSION_ERROR)
            return
        if self.mission_type == FENCE and item.command in _POLYGONS and item.params[0] < 3:
            self._abort(M.MAV_MISSION_ERROR)  # "Fence: too few vertices"
            return
        packer = _CRC_ITEM_INT if self._int_mode else _CRC_ITEM_FLOAT
        self._crc = _crc_part(packer.pack(msg.frame, msg.command, msg.autocontinue, msg.param1, msg.param2,
                                          msg.param3, msg.param4, msg.x, msg.y, msg.z), self._crc)
        if msg.current:
            self._current_in_transfer = msg.seq
        self._items.append(item)
        self._seq = msg.seq + 1
        if self._seq < self._count:
            self._request(now_s)
            return
        store, t = self.store, self.mission_type
        if self._crc != store.ids[t]:  # PX4 keeps the stored plan when the same one comes again
            store.replace(t, self._items, self._crc, max(self._current_in_transfer, 0))
        self.state = _IDLE
        store.transfer_in_progress = False
        self._ack(self._partner, M.MAV_MISSION_ACCEPTED, self._crc)

    def _on_clear_all(self, msg: Message, src: tuple[int, int], now_s: float) -> None:
        if self.state != _IDLE:
            self._text(M.MAV_SEVERITY_CRITICAL, "WPM: IGN CLEAR CMD: Busy")
            return
        self._last_recv_s = now_s
        self.mission_type = msg.mission_type
        if msg.mission_type in MAX_COUNT or msg.mission_type == ALL_TYPES:
            self.store.clear(msg.mission_type)
        self._ack(src, M.MAV_MISSION_ACCEPTED)

    _HANDLERS: dict[int, Callable[[MissionManager, Message, tuple[int, int], float], None]] = {}

    def _abort(self, result: int) -> None:
        self._ack(self._partner, result)
        self.state = _IDLE
        self.store.transfer_in_progress = False

    # ---- items ----------------------------------------------------------------------------
    def _parse(self, msg: Message) -> tuple[MissionItem | None, int]:
        """parse_mavlink_mission_item, then what dataman keeps of it (as format_ gives it back)."""
        frame, cmd = msg.frame, msg.command
        p1, p2, p3, p4 = (_f32(v) for v in (msg.param1, msg.param2, msg.param3, msg.param4))
        z = _f32(msg.z)
        if frame in _GLOBAL_FRAMES or (self._int_mode and frame in _GLOBAL_INT_FRAMES):
            if cmd not in _GLOBAL_COMMANDS:
                return None, M.MAV_MISSION_UNSUPPORTED
            if cmd in _ROI_ANY_FRAME and _c_int(p1) not in (M.MAV_ROI_LOCATION, M.MAV_ROI_NONE):
                return None, M.MAV_MISSION_INVALID_PARAM1
            scale = 1e-7 if self._int_mode else 1.0
            lat, lon = msg.x * scale, msg.y * scale
            return MissionItem(cmd, True, frame in _RELATIVE_FRAMES, msg.autocontinue,
                               self._global_params(cmd, p1, p2, p3, p4), lat, lon, z), M.MAV_MISSION_ACCEPTED
        if frame == M.MAV_FRAME_MISSION:
            if cmd not in _MISSION_FRAME_COMMANDS:
                return None, M.MAV_MISSION_UNSUPPORTED
            if cmd in _ROI_ANY_FRAME and _c_int(p1) not in (M.MAV_ROI_NONE, M.MAV_ROI_WPNEXT, M.MAV_ROI_WPINDEX):
                return None, M.MAV_MISSION_INVALID_PARAM1
            if cmd == M.MAV_CMD_DO_JUMP:  # int16 index, uint16 repeat count
                p1, p2 = float(_c_int(p1)), float(_c_int(p2) & 0xFFFF)
            return MissionItem(cmd, False, False, msg.autocontinue, (p1, p2, p3, p4),
                               _f32(msg.x), _f32(msg.y), z), M.MAV_MISSION_ACCEPTED
        return None, M.MAV_MISSION_UNSUPPORTED_FRAME

    def _global_params(self, cmd: int, p1: float, p2: float, p3: float, p4: float) -> tuple[float, ...]:
        """The params format_mavlink_mission_item gives back for a global item."""
        if self.mission_type == FENCE:  # mission_fence_point_s: a vertex count or a radius only
            if cmd in _POLYGONS:
                return (float(_c_int(p1 + 0.5) & 0xFFFF), 0.0, 0.0, 0.0)
            return (p1, 0.0, 0.0, 0.0)
        if cmd == M.MAV_CMD_NAV_WAYPOINT:
            return (p1, p2, 0.0, _yaw_deg(p4))
        if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            return (0.0, 0.0, p3, _yaw_deg(p4))
        if cmd == M.MAV_CMD_NAV_LOITER_TIME:
            return (p1, 1.0 if p2 > 0 else 0.0, p3, 1.0 if p4 > 0 else 0.0)
        if cmd == M.MAV_CMD_NAV_LAND:
            return (0.0, float(_c_int(p2) & 0xFFFF), 0.0, _yaw_deg(p4))
        if cmd in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_VTOL_TAKEOFF, M.MAV_CMD_NAV_VTOL_LAND):
            return (0.0, 0.0, 0.0, _yaw_deg(p4))
        if cmd == M.MAV_CMD_NAV_LOITER_TO_ALT:
            return (1.0 if p1 > 0 else 0.0, p2, 0.0, 1.0 if p4 > 0 else 0.0)
        if cmd in _POLYGONS:
            return (float(_c_int(p1 + 0.5) & 0xFFFF), 0.0, 0.0, 0.0)
        if cmd in _CIRCLES:
            return (p1, 0.0, 0.0, 0.0)
        return (0.0, 0.0, 0.0, 0.0)

    def _format(self, item: MissionItem, seq: int) -> Message:
        sysid, compid = self._partner
        current = 1 if seq == self.store.current_seq else 0  # PX4 flags fence items so too
        autocontinue = 0 if self.mission_type == FENCE else item.autocontinue
        if item.is_global:
            relative = item.relative_alt and self.mission_type != FENCE
            if self._int_mode:
                frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if relative else M.MAV_FRAME_GLOBAL_INT
                x, y = _int32(item.x * 1e7), _int32(item.y * 1e7)
            else:
                frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT if relative else M.MAV_FRAME_GLOBAL
                x, y = _f32(item.x), _f32(item.y)
        else:
            frame = M.MAV_FRAME_MISSION
            x, y = (_int32(item.x), _int32(item.y)) if self._int_mode else (item.x, item.y)
        cls = M.MAVLink_mission_item_int_message if self._int_mode else M.MAVLink_mission_item_message
        return cls(sysid, compid, seq, frame, item.command, current, autocontinue, *item.params, x, y, item.z,
                   self.mission_type)


MissionManager._HANDLERS = {
    M.MAVLINK_MSG_ID_MISSION_ACK: MissionManager._on_ack,
    M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: MissionManager._on_set_current,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: MissionManager._on_request_list,
    M.MAVLINK_MSG_ID_MISSION_REQUEST: MissionManager._on_request,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: MissionManager._on_request,
    M.MAVLINK_MSG_ID_MISSION_COUNT: MissionManager._on_count,
    M.MAVLINK_MSG_ID_MISSION_ITEM: MissionManager._on_item,
    M.MAVLINK_MSG_ID_MISSION_ITEM_INT: MissionManager._on_item,
    M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: MissionManager._on_clear_all,
}
