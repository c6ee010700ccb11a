"""A pymavlink ground station on a vehicle's onboard link (blocking: the vehicle runs in
another process), and a setpoint streamer, for the conformance tests."""

from __future__ import annotations

import math
import os
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

M = mavlink2

# custom_mode = main << 16 | sub << 24 (PX4's px4_custom_mode.h)
MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}


def custom_mode(name: str) -> int:
    """'POSCTL' or 'AUTO.LOITER' -> HEARTBEAT custom_mode."""
    main, _, sub = name.partition(".")
    return MAIN[main] << 16 | (AUTO_SUB[sub] << 24 if sub else 0)


def mode_name(custom: int) -> str:
    main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
    m = {v: k for k, v in MAIN.items()}.get(main, f"main{main}")
    if main == MAIN["AUTO"]:
        return f"{m}.{ {v: k for k, v in AUTO_SUB.items()}.get(sub, f'sub{sub}') }".replace(" ", "")
    return m


class Gcs:
    """One pymavlink endpoint listening where the vehicle sends (as MAVSDK's udpin does)."""

    def __init__(self, url: str, target_sysid: int, sysid: int = 245, compid: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                               dialect="common")
        self.mav: mavlink2.MAVLink = self.conn.mav
        self.target = target_sysid
        self.texts: list[str] = []
        self._lock = threading.Lock()  # the streamer thread sends too

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> Gcs:
        self.wait_heartbeat()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def send(self, fn: Callable[..., None], *args: Any) -> None:
        with self._lock:
            fn(*args)

    def recv(self, types: str | set[str], timeout_s: float = 3.0,
             cond: Callable[[Any], bool] | None = None) -> Any:
        """The next message of the vehicle of one of types (and cond), None on timeout."""
        wanted = {types} if isinstance(types, str) else types
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None or m.get_srcSystem() != self.target:
                continue
            t = m.get_type()
            if t == "STATUSTEXT":
                self.texts.append(m.text)
            if t in wanted and (cond is None or cond(m)):
                return m

    def wait_heartbeat(self, timeout_s: float = 10.0) -> Any:
        """The autopilot's next heartbeat; then ours, so the vehicle knows us."""
        hb = self.recv("HEARTBEAT", timeout_s, cond=lambda m: m.get_srcComponent() == 1)
        assert hb is not None, f"no HEARTBEAT from system {self.target} within {timeout_s} s"
        self.send(self.mav.heartbeat_send, M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        return hb

    def command(self, command: int, *params: float, timeout_s: float = 3.0) -> Any:
        """COMMAND_LONG to the autopilot; its COMMAND_ACK for this command, None if none came.
        Resent every second, as a ground station does (PX4 acks a repeat again)."""
        p = list(params) + [0.0] * (7 - len(params))
        deadline = time.monotonic() + timeout_s
        confirmation = 0
        while time.monotonic() < deadline:
            self.send(self.mav.command_long_send, self.target, 1, command, confirmation, *p)
            ack = self.recv("COMMAND_ACK", min(1.0, deadline - time.monotonic()),
                            cond=lambda m: m.command == command)
            if ack is not None:
                return ack
            confirmation = min(confirmation + 1, 255)
        return None

    def set_mode(self, name: str, timeout_s: float = 3.0) -> Any:
        c = custom_mode(name)
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            (c >> 16) & 0xFF, (c >> 24) & 0xFF, timeout_s=timeout_s)

    def heartbeat(self, timeout_s: float = 3.0) -> Any:
        hb = self.recv("HEARTBEAT", timeout_s, cond=lambda m: m.get_srcComponent() == 1)
        assert hb is not None, "no HEARTBEAT"
        return hb

    def wait_mode(self, name: str, timeout_s: float) -> Any:
        """The first heartbeat showing mode name, None if none within timeout_s."""
        want = custom_mode(name)
        return self.recv("HEARTBEAT", timeout_s,
                         cond=lambda m: m.get_srcComponent() == 1 and m.custom_mode == want)

    def wait_armed(self, armed: bool, timeout_s: float) -> Any:
        return self.recv("HEARTBEAT", timeout_s, cond=lambda m: m.get_srcComponent() == 1 and bool(
            m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed)

    def position(self, timeout_s: float = 2.0) -> Any:
        m = self.recv("LOCAL_POSITION_NED", timeout_s)
        assert m is not None, "no LOCAL_POSITION_NED"
        return m

    def param(self, name: str, timeout_s: float = 3.0) -> Any:
        """PARAM_REQUEST_READ by name; its PARAM_VALUE, None if none came (retried each second)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(self.mav.param_request_read_send, self.target, 1, name.encode(), -1)
            m = self.recv("PARAM_VALUE", min(1.0, deadline - time.monotonic()),
                          cond=lambda m: m.param_id == name)
            if m is not None:
                return m
        return None

    def param_set(self, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32,
                  timeout_s: float = 3.0) -> Any:
        """PARAM_SET; the PARAM_VALUE that answers it, None if none came (sent once: a repeat
        would be a second write). PX4 may send an earlier value of the name again (its own
        change broadcast) before the answer: the first one carrying the written bits is the
        answer, else the last one seen within timeout_s."""
        sent = struct.pack("<f", value)
        self.send(self.mav.param_set_send, self.target, 1, name.encode(), value, ptype)
        deadline = time.monotonic() + timeout_s
        last = None
        while (left := deadline - time.monotonic()) > 0:
            m = self.recv("PARAM_VALUE", left, cond=lambda m: m.param_id == name)
            if m is None:
                break
            if struct.pack("<f", m.param_value) == sent:
                return m
            last = m
        return last

    def takeoff(self) -> Any:
        nan = math.nan
        return self.command(M.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan, nan)


class SetpointStream:
    """Streams one SET_POSITION_TARGET_LOCAL_NED (zero velocity, the current altitude by
    velocity only) at rate_hz from a thread, as an offboard client does, until stopped."""

    def __init__(self, gcs: Gcs, rate_hz: float = 20.0,
                 vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self._gcs, self._period_s, self.vel = gcs, 1.0 / rate_hz, vel_ned_mps
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._t0 = time.monotonic()

    def _run(self) -> None:
        mask = 0b110111000111  # velocity only (ignore position, acceleration, yaw, yaw rate)
        while not self._stop.is_set():
            ms = int((time.monotonic() - self._t0) * 1000)
            self._gcs.send(self._gcs.mav.set_position_target_local_ned_send, ms, self._gcs.target, 1,
                           M.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, *self.vel, 0, 0, 0, 0, 0)
            self._stop.wait(self._period_s)

    def __enter__(self) -> SetpointStream:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def __exit__(self, *exc: object) -> None:
        self.stop()
