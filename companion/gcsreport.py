"""Avoidance the ground station sees: STATUSTEXT and COLLISION (id 247) through PX4.

An operator in QGroundControl otherwise cannot tell why a vehicle left its path. Every tick
the companion looks at what it avoids (obstacle tracks of any source, vehicles outside its own
formation: the formation's members fly the common acceleration together and are not threats)
on their current straight courses; a *threat* is one whose closest approach comes within
``ttc_threshold_s`` and closer than the separation the avoidance keeps (an obstacle's radius
plus ``d_safe``; ``d_safe`` for a vehicle). For each threat the companion sends:

- a STATUSTEXT (WARNING) naming it and its time to closest approach, once when it appears and
  then at most every ``statustext_every_s`` while it lasts, and at most
  :data:`STATUSTEXT_PER_S_MAX` a second over all threats (a crowded sky is not a text flood);
- a COLLISION at most every ``collision_every_s`` per threat, and one with threat level NONE
  when it is over: ``src`` ADS-B (0) for ``adsb`` tracks, with the ICAO address as ``id``,
  else MAVLINK_GPS_GLOBAL_INT (1, a fleet vehicle or tracker), with the vehicle id or a CRC-32
  of the track id; ``action`` MOVE_HORIZONTALLY (3) or ASCEND_OR_DESCEND (2) by the larger part
  of the acceleration flown; ``threat_level`` HIGH (2) when the straight courses would collide
  (closer than the radius alone) or meet within half the threshold, else LOW (1).

How they reach PX4 (measured on PX4 SITL v1.17.0-alpha1, docs/clocks-and-gcs.md): PX4's
SITL links forward (``mavlink start -f``) every message with no target of its own, source ids
kept, to its other links. Two senders:

- :class:`ComponentSender` (``[gcs] component_url``, recommended on UDP): a second MAVLink
  component with pymavlink, with the vehicle's system id and ``component_id`` (191, onboard
  computer), sending to PX4's onboard port. QGroundControl shows STATUSTEXT under the vehicle
  whose system id sent it, so this is the one a ground station attributes to the vehicle.
- :class:`MavsdkSender` (default): MAVSDK's ``mavlink_direct`` on the companion's own link
  (works on a serial link too). MAVSDK sends with its own ids (245/190 as a ground-station
  client), which PX4 forwards as they are: a pymavlink or MAVProxy client sees them; QGC may not
  attribute them to the vehicle.
"""

from __future__ import annotations

import json
import logging
import math
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import msgspec
import numpy as np

from .logs import event
from .schema import ObstacleTrack
from .structs import Strict

log = logging.getLogger("companion.gcs")

__all__ = ["ComponentSender", "GcsReporter", "GcsSettings", "MavsdkSender", "Threat",
           "closest_approach", "threats_in"]

#: MAVLink enums (common.xml).
MAV_SEVERITY_WARNING, MAV_SEVERITY_INFO = 4, 6
MAV_COLLISION_SRC_ADSB, MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT = 0, 1
ACTION_NONE, ACTION_ASCEND_OR_DESCEND, ACTION_MOVE_HORIZONTALLY = 0, 2, 3
THREAT_NONE, THREAT_LOW, THREAT_HIGH = 0, 1, 2
#: STATUSTEXT over all threats, at most this many a second.
STATUSTEXT_PER_S_MAX = 2
#: COLLISION over all threats, at most this many a second (the soonest threats first).
COLLISION_PER_S_MAX = 10
#: Threats are looked for at most this often (500 tracks: 0.7 ms of CPU per look, measured
#: on this 2-core machine under load; the messages' own rates are lower still).
EVALUATE_EVERY_S = 0.2
#: STATUSTEXT's text field.
STATUSTEXT_LEN = 50


class GcsSettings(Strict):
    """``[gcs]`` of the fleet file (or a vehicle's override)."""

    #: Tell the ground station about threats (STATUSTEXT and COLLISION).
    enabled: bool = True
    #: A threat is one whose closest approach is at most this far ahead, seconds.
    ttc_threshold_s: float = 10.0
    statustext_every_s: float = 5.0
    collision_every_s: float = 1.0
    #: A pymavlink URL to PX4's onboard port for a second component (``udpout:HOST:PORT``,
    #: PX4 SITL instance i: ``udpout:127.0.0.1:14580+i``); "": MAVSDK's ``mavlink_direct``.
    component_url: str = ""
    component_id: int = 191

    def __post_init__(self) -> None:
        for name, low, high in (("ttc_threshold_s", 0.1, 600.0), ("statustext_every_s", 0.5, 3600.0),
                                ("collision_every_s", 0.1, 3600.0), ("component_id", 1, 255)):
            value = getattr(self, name)
            if not (math.isfinite(value) and low <= value <= high):
                raise msgspec.ValidationError(f"{name} must be in [{low:g}, {high:g}], got {value}")
        if self.component_url and not self.component_url.startswith(("udpout:", "udp:", "tcp:")):
            raise msgspec.ValidationError("component_url must be a pymavlink URL such as "
                                          f"udpout:127.0.0.1:14580, got {self.component_url!r}")


class Candidate(NamedTuple):
    """Something avoided, as last heard (fleet NED): ``item`` an ObstacleTrack or a
    VehicleState, ``age_s`` its age now. Its name and MAVLink ids are worked out only if it
    is a threat (:meth:`identity`): a sky of 500 aircraft costs one vectorised pass a tick."""

    key: str
    fleet: str
    own_fleet: bool
    item: Any
    age_s: float
    #: The separation the avoidance keeps from it, and the one a collision is, m.
    keep_m: float
    collide_m: float

    def identity(self) -> tuple[str, int, int]:
        """(label, COLLISION src, COLLISION id)."""
        item = self.item
        if isinstance(item, ObstacleTrack):
            icao = _hex(item.id[5:]) if item.source == "adsb" and item.id.startswith("adsb-") \
                else None
            if icao is not None:
                return f"{item.source} {item.id}", MAV_COLLISION_SRC_ADSB, icao
            return (f"{item.source} {item.id}", MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT,
                    zlib.crc32(self.key.encode()))
        if self.own_fleet:
            return f"vehicle {item.id}", MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT, item.id
        return (f"{self.fleet} vehicle {item.id}", MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT,
                zlib.crc32(self.key.encode()))


@dataclass(frozen=True)
class Threat:
    key: str
    label: str
    src: int
    mav_id: int
    t_cpa_s: float
    horizontal_m: float
    vertical_m: float
    collide: bool


def closest_approach(rel_pos_m: np.ndarray, rel_vel_mps: np.ndarray) -> tuple[float, np.ndarray]:
    """Time (>= 0) of the closest approach of two straight courses and the offset then."""
    speed2 = float(rel_vel_mps @ rel_vel_mps)
    t_s = 0.0 if speed2 < 1e-12 else max(0.0, -float(rel_pos_m @ rel_vel_mps) / speed2)
    return t_s, rel_pos_m + rel_vel_mps * t_s


def threats_in(own_pos_m: np.ndarray, own_vel_mps: np.ndarray, candidates: Iterable[Candidate],
               ttc_threshold_s: float) -> list[Threat]:
    """The candidates in conflict within the threshold, soonest first (one numpy pass)."""
    cands = list(candidates)
    if not cands:
        return []
    items = [c.item for c in cands]
    centre = np.array([getattr(i, "centre_ned_m", None) or i.position_ned_m for i in items],
                      dtype=float)
    vel = np.array([i.velocity_ned_mps for i in items], dtype=float)
    age = np.array([c.age_s for c in cands])
    keep = np.array([c.keep_m for c in cands])
    rel = centre + vel * age[:, None] - np.asarray(own_pos_m, dtype=float)
    w = vel - np.asarray(own_vel_mps, dtype=float)
    speed2 = np.einsum("ij,ij->i", w, w)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(speed2 < 1e-12, 0.0, -np.einsum("ij,ij->i", rel, w) / speed2)
    t = np.maximum(t, 0.0)
    miss = rel + w * t[:, None]
    distance = np.linalg.norm(miss, axis=1)
    found = []
    for k in np.nonzero((t <= ttc_threshold_s) & (distance < keep))[0]:
        c = cands[k]
        label, src, mav_id = c.identity()
        found.append(Threat(c.key, label, src, mav_id, float(t[k]),
                            float(np.hypot(miss[k, 0], miss[k, 1])), abs(float(miss[k, 2])),
                            bool(distance[k] < c.collide_m)))
    return sorted(found, key=lambda th: th.t_cpa_s)


def candidates_from(view: Any, now_s: float, d_safe_m: float, forget_s: float) -> Iterator[Candidate]:
    """What a :class:`companion.fleetview.FleetView` holds to avoid, as of ``now_s``: every
    obstacle track, every vehicle that is not a member of the own formation."""
    for key, history in view.obstacles.items():
        track = history.items[-1]
        age = now_s - track.t_meas_s
        if age <= forget_s:
            yield Candidate(key, "", False, track, age, track.radius_m + d_safe_m, track.radius_m)
    for (fleet, vid), history in view.vehicles.items():
        state = history.items[-1]
        age = now_s - state.t_meas_s
        if vid == view.own_id and fleet == view.fleet or age > forget_s \
                or view.is_member(state, fleet):
            continue
        yield Candidate(f"{fleet}/{vid}", fleet, fleet == view.fleet, state, age, d_safe_m,
                        0.5 * d_safe_m)


def _hex(text: str) -> int | None:
    try:
        value = int(text, 16)
    except ValueError:
        return None
    return value if 0 <= value <= 0xFFFFFF else None


class Sender(Protocol):
    def send(self, name: str, fields: dict[str, Any]) -> None: ...
    def close(self) -> None: ...


class GcsReporter:
    """Which messages a tick sends (pure but for the clock it is given)."""

    def __init__(self, settings: GcsSettings) -> None:
        self.settings = settings
        self._told_s: dict[str, float] = {}  # STATUSTEXT, by threat
        self._collision_s: dict[str, float] = {}
        self._ids: dict[str, tuple[int, int]] = {}  # (src, id) of each current threat
        self._seen_s: dict[str, float] = {}
        self._texts: list[float] = []
        self._collisions: list[float] = []
        #: Messages decided, by name (what the summary says was sent).
        self.sent = {"STATUSTEXT": 0, "COLLISION": 0}

    def observe(self, now_s: float, threats: list[Threat], accel_ned_mps2: np.ndarray
                ) -> list[tuple[str, dict[str, Any]]]:
        out: list[tuple[str, dict[str, Any]]] = []
        s = self.settings
        a = np.asarray(accel_ned_mps2, dtype=float)
        action = (ACTION_ASCEND_OR_DESCEND if abs(a[2]) > math.hypot(a[0], a[1])
                  else ACTION_MOVE_HORIZONTALLY)
        self._texts = [t for t in self._texts if t > now_s - 1.0]
        self._collisions = [t for t in self._collisions if t > now_s - 1.0]
        for t in threats:
            self._ids[t.key] = (t.src, t.mav_id)
            self._seen_s[t.key] = now_s
            level = THREAT_HIGH if t.collide or t.t_cpa_s <= 0.5 * s.ttc_threshold_s else THREAT_LOW
            if (now_s - self._collision_s.get(t.key, -math.inf) >= s.collision_every_s
                    and len(self._collisions) < COLLISION_PER_S_MAX):
                self._collision_s[t.key] = now_s
                self._collisions.append(now_s)
                out.append(("COLLISION", _collision(t, action, level)))
            if (now_s - self._told_s.get(t.key, -math.inf) >= s.statustext_every_s
                    and len(self._texts) < STATUSTEXT_PER_S_MAX):
                self._told_s[t.key] = now_s
                self._texts.append(now_s)
                text = (f"Avoiding {t.label}: CPA in {t.t_cpa_s:.1f}s, "
                        f"{math.hypot(t.horizontal_m, t.vertical_m):.0f}m")
                out.append(("STATUSTEXT", {"severity": MAV_SEVERITY_WARNING,
                                           "text": text[:STATUSTEXT_LEN], "id": 0, "chunk_seq": 0}))
        # Over once absent for a COLLISION interval (a threat at the edge does not flap);
        # its STATUSTEXT interval outlives it, so one that comes back is not told again at once.
        for key in [k for k, seen in self._seen_s.items() if now_s - seen > s.collision_every_s]:
            src, mav_id = self._ids.pop(key)
            del self._seen_s[key]
            self._collision_s.pop(key, None)
            out.append(("COLLISION", {"src": src, "id": mav_id, "action": ACTION_NONE,
                                      "threat_level": THREAT_NONE, "time_to_minimum_delta": 0.0,
                                      "altitude_minimum_delta": 0.0,
                                      "horizontal_minimum_delta": 0.0}))
        for key in [k for k, told in self._told_s.items()
                    if k not in self._ids and now_s - told > s.statustext_every_s]:
            del self._told_s[key]
        for name, _ in out:
            self.sent[name] += 1
        return out


def _collision(t: Threat, action: int, level: int) -> dict[str, Any]:
    return {"src": t.src, "id": t.mav_id, "action": action, "threat_level": level,
            "time_to_minimum_delta": round(t.t_cpa_s, 3), "altitude_minimum_delta": round(t.vertical_m, 2),
            "horizontal_minimum_delta": round(t.horizontal_m, 2)}


class MavsdkSender:
    """Through MAVSDK's ``mavlink_direct`` on the companion's link (MAVSDK's own ids)."""

    def __init__(self, plugin: Any) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        self._plugin, self._message = plugin, MavlinkMessage

    def send(self, name: str, fields: dict[str, Any]) -> None:
        self._plugin.send_message(self._message(name, 0, 0, 0, 0, json.dumps(fields)))

    def close(self) -> None:
        pass


class ComponentSender:
    """A second MAVLink component (pymavlink) with the vehicle's system id."""

    def __init__(self, url: str, sysid: int, compid: int) -> None:
        import os

        from pymavlink import mavutil

        # MAVLink 2: pymavlink picks its dialect by this variable when connecting, and PX4
        # (and the emulator) want MAVLink 2 framing from a MAVLink 2 peer.
        os.environ["MAVLINK20"] = "1"
        self._conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                                dialect="common", autoreconnect=True)
        self._dialect = mavutil.mavlink

    def send(self, name: str, fields: dict[str, Any]) -> None:
        """Fields the dialect has (pymavlink's STATUSTEXT may lack MAVLink 2's id, chunk_seq)."""
        known = getattr(self._dialect, f"MAVLink_{name.lower()}_message").fieldnames
        f = {k: v for k, v in fields.items() if k in known}
        if name == "STATUSTEXT":
            f["text"] = f["text"].encode()
        getattr(self._conn.mav, f"{name.lower()}_send")(**f)

    def close(self) -> None:
        self._conn.close()


class GcsReport:
    """One daemon's reporting: threats from its view, messages through its sender."""

    def __init__(self, settings: GcsSettings, sender: Sender) -> None:
        self.reporter = GcsReporter(settings)
        self.sender = sender
        self.failed = 0
        self._next_s = -math.inf

    @classmethod
    def start(cls, settings: GcsSettings, direct_plugin: Any, vehicle_sysid: int | None
              ) -> GcsReport | None:
        if not settings.enabled:
            return None
        if settings.component_url:
            sender: Sender = ComponentSender(settings.component_url, vehicle_sysid or 1,
                                             settings.component_id)
            how = f"a second MAVLink component ({vehicle_sysid}/{settings.component_id}) at {settings.component_url}"
        else:
            sender, how = MavsdkSender(direct_plugin), "MAVSDK mavlink_direct (MAVSDK's own ids)"
        event(log, "gcs_report", sender=how, ttc_threshold_s=settings.ttc_threshold_s,
              why="threats are told to the ground station as STATUSTEXT and COLLISION via PX4")
        return cls(settings, sender)

    def tick(self, now_s: float, pos_m: np.ndarray, vel_mps: np.ndarray, accel: np.ndarray,
             view: Any, d_safe_m: float, forget_s: float) -> None:
        """Look for threats at most every :data:`EVALUATE_EVERY_S` (the messages' own rates
        are lower still), and send what the reporter decides."""
        if now_s < self._next_s:
            return
        self._next_s = now_s + EVALUATE_EVERY_S
        threats = threats_in(pos_m, vel_mps, candidates_from(view, now_s, d_safe_m, forget_s),
                             self.reporter.settings.ttc_threshold_s)
        for name, fields in self.reporter.observe(now_s, threats, accel):
            try:
                self.sender.send(name, fields)
            except Exception as exc:  # noqa: BLE001  reporting never stops the control loop
                self.failed += 1
                if self.failed in (1, 10, 100) or self.failed % 1000 == 0:
                    event(log, "gcs_send_failed", logging.WARNING, message=name,
                          count=self.failed, why=f"{type(exc).__name__}: {exc}"[:200])
            if name == "STATUSTEXT":
                event(log, "gcs_told", text=fields["text"])

    def tell(self, severity: int, text: str) -> bool:
        """One STATUSTEXT of the companion's own (a refusal, a change taken), through the same
        sender as the threats; cut to :data:`STATUSTEXT_LEN`. False: it could not be sent (said
        in the log; telling never stops the flight)."""
        fields = {"severity": severity, "text": text[:STATUSTEXT_LEN], "id": 0, "chunk_seq": 0}
        try:
            self.sender.send("STATUSTEXT", fields)
        except Exception as exc:  # noqa: BLE001  reporting never stops the control loop
            self.failed += 1
            event(log, "gcs_send_failed", logging.WARNING, message="STATUSTEXT",
                  why=f"{type(exc).__name__}: {exc}"[:200])
            return False
        event(log, "gcs_told", text=fields["text"])
        return True

    def close(self) -> None:
        event(log, "gcs_summary", **{k.lower(): v for k, v in self.reporter.sent.items()},
              failed=self.failed)
        self.sender.close()
