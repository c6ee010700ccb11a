"""ADS-B traffic as obstacle tracks: PX4's ADSB_VEHICLE (id 246) in, :class:`ObstacleTrack` out.

Pure (no I/O, no clock): the link hands each ADSB_VEHICLE's fields and its receipt time to
:meth:`AdsbTraffic.offer`, which checks them, converts them into the fleet frame and says
whether to publish. Every refusal is counted by reason (:attr:`AdsbTraffic.counts`); none
raises. The rules (docs/adsb.md):

- *Refused*: a missing field, an ICAO address outside 24 bits, lat/lon outside
  [-90, 90]/[-180, 180], an altitude outside [:data:`ALT_MIN_M`, :data:`ALT_MAX_M`], a heading
  outside [0, 360), a speed beyond :data:`SPEED_MAX_MPS` across or :data:`CLIMB_MAX_MPS` up or
  down, no valid coordinates or altitude flag, a report older than ``max_tslc_s`` (stale),
  a position that jumped from where the aircraft's track says it can be (an address flipping
  between two positions: the established one is kept until it falls silent for
  ``reacquire_s``).
- *Ignored*: the fleet's own ADS-B Out (ICAO addresses and callsigns of the fleet file), and
  aircraft farther than ``max_range_m`` across from the reference point (the own vehicle).
- *Kept, conservatively*: without valid heading or velocity flags the aircraft is avoided at
  rest with its radius grown by ``no_velocity_margin_m``; a pressure altitude (not GNSS)
  grows it by ``pressure_altitude_margin_m``.
- *Bounded*: at most ``max_aircraft`` aircraft tracked (the nearest; a farther newcomer is
  refused when full); each published at most ``publish_hz``.
- *One track per aircraft on the bus*: of the vehicles that hear an aircraft, its *owner*
  (the vehicle whose index among the fleet's live vehicles, :meth:`AdsbTraffic.set_rank`, is
  its ICAO address modulo their number) publishes it; the vehicle ``r`` places after the
  owner publishes it only when the bus has had no track of it for ``r * backup_after_s``
  since it first heard it (the owner missed a report, or does not hear the aircraft), so one
  vehicle publishes at a time; an owner that is gone is no longer live, and the next one
  owns the aircraft. Measurement times are the receipt
  floored to :data:`T_QUANTUM_S`: two vehicles that still publish one broadcast at once (a
  gap filled while the owner was only late) publish tracks of the same measurement time, of
  which every view keeps the first (a duplicate, not counted).

The radius comes from the emitter type (ADSB_VEHICLE carries no NIC/NACp): ``radius_manned_m``
for crewed categories, ``radius_unmanned_m`` for UAVs, ``radius_unknown_m`` for the rest; plus
the position error and ``speed x time_error_s`` (:func:`radius_for`), in the track, so every
receiver avoids the same sphere.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any

import msgspec

from .schema import SCHEMA_VERSION, ObstacleTrack
from .structs import Strict, Vec3

__all__ = ["ADSB_SOURCE", "AdsbSettings", "AdsbTraffic", "Flags", "Refused", "obstacle_id",
           "parse_fields", "predict", "radius_for", "speed_margin_m", "to_fleet_ned"]

#: ObstacleTrack.source of a track made from ADS-B.
ADSB_SOURCE = "adsb"
EARTH_RADIUS_M = 6371000.0
#: The altitudes an aircraft report may have (AMSL): below the Dead Sea shore, above any
#: airliner's ceiling, is garbage.
ALT_MIN_M, ALT_MAX_M = -500.0, 25000.0
#: Ground speed across (a jet near Mach 1 at altitude) and climb/descent beyond which a report
#: is garbage.
SPEED_MAX_MPS, CLIMB_MAX_MPS = 350.0, 100.0
#: Measurement times are floored to this (s): one broadcast heard by several vehicles within
#: it has one measurement time (it ages a report by at most this: 0.9 m at 45 m/s).
T_QUANTUM_S = 0.02
#: How hard an aircraft may manoeuvre between two reports (2 g), for the jump test.
MANOEUVRE_MPS2 = 20.0


class Flags:
    """ADSB_FLAGS (MAVLink common.xml)."""

    VALID_COORDS = 1
    VALID_ALTITUDE = 2
    VALID_HEADING = 4
    VALID_VELOCITY = 8
    VALID_CALLSIGN = 16
    VALID_SQUAWK = 32
    SIMULATED = 64


#: ADSB_EMITTER_TYPE values of crewed aircraft: light, small, large, high-vortex large, heavy,
#: highly manoeuvrable, rotorcraft, glider, lighter-than-air, parachute, ultralight.
MANNED_EMITTERS = frozenset({1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12})
#: ADSB_EMITTER_TYPE_UAV.
UAV_EMITTER = 14
#: ADSB_ALTITUDE_TYPE_PRESSURE_QNH (1 is GEOMETRIC: GNSS, AMSL).
PRESSURE_ALTITUDE = 0

Metres = Annotated[float, msgspec.Meta(ge=0.0, le=1e5)]


class AdsbSettings(Strict):
    """``[adsb]`` of the fleet file."""

    #: Subscribe to PX4's ADSB_VEHICLE and publish what is heard (source ``adsb``).
    enabled: bool = True
    #: Sphere radius by emitter type. PX4's NAV_TRAFF_A_RADM (500 m) and NAV_TRAFF_A_RADU (10 m)
    #: are distances at which PX4 *warns or returns*; these are spheres the planner keeps out
    #: of (plus ``d_safe``), with ``position_error_m`` and the speed term (``time_error_s``)
    #: added: a UAV 5 m (a large drone and its own position error), 15 m in all by default
    #: when hovering; a crewed aircraft 150 m (500 ft, the
    #: near-mid-air-collision distance; it cannot see a small drone and will not give way).
    radius_manned_m: Annotated[float, msgspec.Meta(gt=0.0, le=1e4)] = 150.0
    radius_unmanned_m: Annotated[float, msgspec.Meta(gt=0.0, le=1e4)] = 5.0
    #: No emitter type, or one that is neither (surface vehicles, obstacles, unassigned): as
    #: crewed, the safe side.
    radius_unknown_m: Annotated[float, msgspec.Meta(gt=0.0, le=1e4)] = 150.0
    #: The reported position's error (ADSB_VEHICLE carries no NACp; 10 m is NACp 10's bound,
    #: 95 %), added to every radius.
    position_error_m: Metres = 10.0
    #: How far off in time a reported position may be (s): the report's uncompensated
    #: latency (14 CFR 91.227 allows ADS-B Out 0.6 s), the receiver's and PX4's forwarding,
    #: and the fleet's clocks (:mod:`companion.vehicleclock`'s bound). A position that old is
    #: ``speed x time_error_s`` behind along the aircraft's track, so that is added to its
    #: radius (:func:`radius_for`): 0.6 s x 45 m/s = 27 m. The runner's simulated ADS-B writes
    #: what its own chain needs.
    time_error_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.6
    #: Each report moves the track this share of the way from its prediction to the reported
    #: position (1: the raw report). 0.3 keeps ~0.4 of a report's noise (a constant-velocity
    #: alpha filter on the reported velocity); a report that jumps is refused, not smoothed.
    position_gain: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.3
    no_velocity_margin_m: Metres = 30.0
    pressure_altitude_margin_m: Metres = 30.0
    #: Reports whose time since last communication (tslc) exceeds this are stale.
    max_tslc_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 2.0
    #: A position further than this (plus 2 g of manoeuvre) from the track's prediction is a
    #: jump (5 m noise gives differences of ~15 m; a flip of 1 km is far beyond). No more than
    #: the bus's own gate (:data:`companion.plausibility.ADSB_SLACK_M`), which would refuse it.
    jump_m: Annotated[float, msgspec.Meta(gt=0.0, le=1e5)] = 50.0
    #: A track silent this long is started afresh by its next report (a real jump).
    reacquire_s: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)] = 3.0
    #: Aircraft farther across than this from the own vehicle are not tracked.
    max_range_m: Annotated[float, msgspec.Meta(gt=0.0, le=1e6)] = 5000.0
    #: Aircraft tracked at once (the nearest): the memory and CPU bound.
    max_aircraft: Annotated[int, msgspec.Meta(ge=1, le=10000)] = 50
    #: Each aircraft is published at most this often (by this vehicle, or any: see the doc).
    publish_hz: Annotated[float, msgspec.Meta(gt=0.0, le=50.0)] = 2.0
    #: A vehicle ``r`` places after an aircraft's owner publishes it when the bus has had no
    #: track of it for ``r`` times this: longer than the receiver's interval between two
    #: reports of one aircraft (1 s at 1 Hz), shorter than two of them.
    backup_after_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 1.5
    #: ICAO addresses and callsigns that are the fleet's own ADS-B Out (besides those the
    #: ``[[vehicles]]`` entries declare): never obstacles.
    ignore_icao: list[Annotated[int, msgspec.Meta(ge=0, le=0xFFFFFF)]] = []
    ignore_callsigns: list[str] = []


class Refused(ValueError):
    """An ADSB_VEHICLE that is not used; ``reason`` is its counter's name."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Report:
    """One ADSB_VEHICLE in SI units, checked."""

    icao: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    altitude_type: int
    heading_deg: float
    speed_mps: float
    climb_mps: float
    callsign: str
    emitter_type: int
    tslc_s: float
    flags: int


_FIELDS = ("ICAO_address", "lat", "lon", "altitude_type", "altitude", "heading", "hor_velocity",
           "ver_velocity", "callsign", "emitter_type", "tslc", "flags")


def _number(fields: Mapping[str, Any], name: str) -> float:
    value = fields.get(name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise Refused("missing_field", f"{name} is {value!r}")
    if not math.isfinite(value):
        raise Refused("out_of_range", f"{name} is not finite")
    return float(value)


def parse_fields(fields: Mapping[str, Any]) -> Report:
    """ADSB_VEHICLE's fields as MAVLink sends them (degE7, mm, cdeg, cm/s; pymavlink's and
    MAVSDK ``mavlink_direct``'s names) as a checked :class:`Report`; :class:`Refused` says
    why not."""
    missing = [name for name in _FIELDS if name not in fields]
    if missing:
        raise Refused("missing_field", ", ".join(missing))
    values = {name: _number(fields, name) for name in _FIELDS if name != "callsign"}
    callsign = fields["callsign"]
    if isinstance(callsign, (bytes, bytearray)):
        callsign = callsign.decode("ascii", "replace")
    if not isinstance(callsign, str):
        raise Refused("missing_field", f"callsign is {callsign!r}")
    flags = int(values["flags"])
    if not flags & Flags.VALID_COORDS or not flags & Flags.VALID_ALTITUDE:
        raise Refused("invalid_flags", f"flags {flags:#x}: no valid coordinates or altitude")
    icao = int(values["ICAO_address"])
    if not 0 < icao <= 0xFFFFFF:
        raise Refused("out_of_range", f"ICAO address {icao:#x} is not 24 bits")
    lat, lon = values["lat"] / 1e7, values["lon"] / 1e7
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise Refused("out_of_range", f"lat/lon {lat:.7f}, {lon:.7f}")
    alt = values["altitude"] / 1e3
    if not ALT_MIN_M <= alt <= ALT_MAX_M:
        raise Refused("out_of_range", f"altitude {alt:.0f} m outside [{ALT_MIN_M:g}, {ALT_MAX_M:g}]")
    heading, speed, climb = values["heading"] / 100.0, values["hor_velocity"] / 100.0, \
        values["ver_velocity"] / 100.0
    if flags & Flags.VALID_HEADING and not 0.0 <= heading < 360.0:
        raise Refused("out_of_range", f"heading {heading:g} deg outside [0, 360)")
    if flags & Flags.VALID_VELOCITY and not (0.0 <= speed <= SPEED_MAX_MPS
                                             and abs(climb) <= CLIMB_MAX_MPS):
        raise Refused("out_of_range", f"speed {speed:g} m/s, climb {climb:g} m/s")
    return Report(icao, lat, lon, alt, int(values["altitude_type"]), heading, speed, climb,
                  callsign.rstrip("\x00 ").strip(), int(values["emitter_type"]),
                  values["tslc"], flags)


def to_fleet_ned(origin: tuple[float, float, float], lat_deg: float, lon_deg: float,
                 alt_amsl_m: float) -> Vec3:
    """A geodetic position in the fleet's NED frame: the equirectangular projection around the
    fleet origin that :class:`companion.link.FrameMap` uses for the vehicles themselves (the
    two must agree, or every aircraft would sit off by their difference)."""
    lat0, lon0, alt0 = origin
    north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return north, east, alt0 - alt_amsl_m


def radius_for(report: Report, settings: AdsbSettings) -> float:
    """The sphere an aircraft is avoided as (see :class:`AdsbSettings`): the emitter type's
    size, the position error, and ``speed x time_error_s`` (a fast aircraft's position is
    that far off along its track when the report's time is that far off; every receiver
    then avoids the same sphere, as published)."""
    if report.emitter_type == UAV_EMITTER:
        radius = settings.radius_unmanned_m
    elif report.emitter_type in MANNED_EMITTERS:
        radius = settings.radius_manned_m
    else:
        radius = settings.radius_unknown_m
    radius += settings.position_error_m
    if not report.flags & Flags.VALID_HEADING or not report.flags & Flags.VALID_VELOCITY:
        radius += settings.no_velocity_margin_m
    else:
        radius += speed_margin_m(report.speed_mps, report.climb_mps, settings.time_error_s)
    if report.altitude_type == PRESSURE_ALTITUDE:
        radius += settings.pressure_altitude_margin_m
    return radius


def speed_margin_m(speed_mps: float, climb_mps: float, time_error_s: float) -> float:
    """How far an aircraft at ``speed_mps`` across and ``climb_mps`` up moves in
    ``time_error_s``: the along-track error of a position whose time is that uncertain."""
    return math.hypot(speed_mps, climb_mps) * time_error_s


def predict(centre: Vec3, velocity_before: Vec3, velocity_now: Vec3, dt_s: float) -> Vec3:
    """Where a track at ``centre`` with ``velocity_before`` is ``dt_s`` later, when the next
    report says ``velocity_now``: moved at the mean of the two (exact for a steady change of
    velocity between the reports). With the old velocity alone, an aircraft that sped up
    between two reports (one that starts moving, or turns) leaves the filtered track behind
    by ``(1 - position_gain)`` of the change's distance for several reports: 31 m, then 22,
    15, ... for a 45 m/s start at 1 Hz."""
    return tuple(p + 0.5 * (v0 + v1) * dt_s for p, v0, v1 in
                 zip(centre, velocity_before, velocity_now))  # type: ignore[return-value]


def obstacle_id(icao: int) -> str:
    """The track id (and key chunk) of an aircraft: ``adsb-`` and its ICAO address in hex."""
    return f"adsb-{icao:06x}"


@dataclass
class _Aircraft:
    t_s: float
    centre: Vec3
    velocity: Vec3
    #: When this vehicle first heard it.
    first_s: float
    published_s: float = -math.inf


class AdsbTraffic:
    """What one vehicle hears: the aircraft it tracks and what it publishes of them."""

    def __init__(self, settings: AdsbSettings, origin: tuple[float, float, float],
                 rank: tuple[int, int] = (0, 1),
                 own_icao: set[int] | frozenset[int] = frozenset(),
                 own_callsigns: set[str] | frozenset[str] = frozenset()) -> None:
        """``rank``: this vehicle's index among the fleet's vehicles and their number."""
        self.settings = settings
        self.origin = origin
        self.index, self.vehicles = rank
        self.own_icao = frozenset(own_icao) | frozenset(settings.ignore_icao)
        self.own_callsigns = frozenset(c.strip().upper() for c in
                                       (*own_callsigns, *settings.ignore_callsigns))
        self.aircraft: dict[int, _Aircraft] = {}
        #: Reports by what became of them: ``published``, ``skipped_heard`` (another vehicle
        #: publishes it), ``rate_limited``, ``own_fleet``, ``too_far``, ``too_many`` and every
        #: :class:`Refused` reason.
        self.counts: Counter[str] = Counter()
        #: The last refusal's reason and detail (for the log line).
        self.last_refused = ""
        #: The farthest tracked aircraft and its distance, while known (see _make_room).
        self._farthest: tuple[int, float] | None = None

    def offer(self, fields: Mapping[str, Any], receipt_s: float,
              reference_ned_m: Vec3 | None = None,
              newest_on_bus: Callable[[str], float | None] = lambda _id: None
              ) -> ObstacleTrack | None:
        """The track to publish for one ADSB_VEHICLE received at ``receipt_s`` (fleet clock),
        or None (counted). ``reference_ned_m``: the own vehicle (fleet frame) for the range
        and the nearest-first bound (None: the fleet origin); ``newest_on_bus``: the newest
        measurement time the bus holds for a track id (another vehicle's publication)."""
        try:
            report = parse_fields(fields)
        except Refused as exc:
            return self._refuse(exc.reason, str(exc))
        s = self.settings
        if report.icao in self.own_icao or (report.flags & Flags.VALID_CALLSIGN and
                                            report.callsign.upper() in self.own_callsigns):
            self.counts["own_fleet"] += 1
            return None
        if report.tslc_s > s.max_tslc_s:
            return self._refuse("stale", f"tslc {report.tslc_s:g} s > {s.max_tslc_s:g}")
        t_meas = math.floor((receipt_s - report.tslc_s) / T_QUANTUM_S) * T_QUANTUM_S
        centre = to_fleet_ned(self.origin, report.lat_deg, report.lon_deg, report.alt_m)
        velocity: Vec3 = (0.0, 0.0, 0.0)
        if report.flags & Flags.VALID_HEADING and report.flags & Flags.VALID_VELOCITY:
            h = math.radians(report.heading_deg)
            velocity = (report.speed_mps * math.cos(h), report.speed_mps * math.sin(h),
                        -report.climb_mps)
        ref = reference_ned_m or (0.0, 0.0, 0.0)
        across_m = math.hypot(centre[0] - ref[0], centre[1] - ref[1])
        if across_m > s.max_range_m:
            self.counts["too_far"] += 1
            return None
        known = self.aircraft.get(report.icao)
        predicted: Vec3 | None = None
        if known is not None and t_meas - known.t_s <= s.reacquire_s:
            dt = t_meas - known.t_s
            if dt < 0.0:
                return self._refuse("out_of_order", f"{-dt:.2f} s older than the last report")
            predicted = predict(known.centre, known.velocity, velocity, dt)
            miss = math.dist(centre, predicted)
            allowed = s.jump_m + 0.5 * MANOEUVRE_MPS2 * dt * dt
            if miss > allowed:
                return self._refuse("position_jump", f"{obstacle_id(report.icao)} {miss:.0f} m "
                                    f"from its track ({allowed:.0f} m allowed in {dt:.2f} s)")
        if known is None:
            if len(self.aircraft) >= s.max_aircraft and not self._make_room(across_m, ref):
                self.counts["too_many"] += 1
                return None
            known = self.aircraft[report.icao] = _Aircraft(t_meas, centre, velocity, t_meas)
        else:
            if predicted is not None:  # else silent for reacquire_s: started afresh
                g = s.position_gain
                centre = tuple(p + g * (c - p) for p, c in zip(predicted, centre))  # type: ignore[assignment]
            known.t_s, known.centre, known.velocity = t_meas, centre, velocity
        ident = obstacle_id(report.icao)
        if t_meas - known.published_s < 1.0 / s.publish_hz:
            self.counts["rate_limited"] += 1
            return None
        heard = newest_on_bus(ident)
        since_s = known.first_s if heard is None else max(heard, known.first_s)
        rank = (self.index - report.icao) % self.vehicles  # 0: the owner
        if rank and t_meas - since_s < rank * s.backup_after_s:
            self.counts["skipped_heard"] += 1
            return None
        known.published_s = t_meas
        self.counts["published"] += 1
        return ObstacleTrack(SCHEMA_VERSION, ident, t_meas, centre, velocity,
                             radius_for(report, s), ADSB_SOURCE)

    def set_rank(self, index: int, vehicles: int) -> None:
        """This vehicle's index among the fleet's live vehicles, and their number."""
        if not 0 <= index < vehicles:
            raise ValueError(f"rank {index} of {vehicles}")
        self.index, self.vehicles = index, vehicles

    def _make_room(self, across_m: float, ref: Vec3) -> bool:
        """Full: drop the farthest tracked aircraft for a nearer newcomer (True), else False.
        The farthest is found once and kept until it is dropped or :meth:`forget` runs (each
        tick): with 500 aircraft heard and 50 kept, 450 newcomers a broadcast would otherwise
        each scan all 50."""
        if self._farthest is None:
            icao = max(self.aircraft, key=lambda i: math.hypot(
                self.aircraft[i].centre[0] - ref[0], self.aircraft[i].centre[1] - ref[1]))
            a = self.aircraft[icao]
            self._farthest = (icao, math.hypot(a.centre[0] - ref[0], a.centre[1] - ref[1]))
        icao, distance_m = self._farthest
        if distance_m <= across_m:
            return False
        del self.aircraft[icao]
        self._farthest = None
        return True

    def forget(self, now_s: float, older_than_s: float) -> None:
        """Drop aircraft not heard for ``older_than_s`` (the fleet's ``forget_s``)."""
        self._farthest = None
        for icao in [i for i, a in self.aircraft.items() if now_s - a.t_s > older_than_s]:
            del self.aircraft[icao]

    def _refuse(self, reason: str, detail: str) -> None:
        self.counts[reason] += 1
        self.last_refused = detail
        return None
