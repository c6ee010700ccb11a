"""PX4's local-NED <-> WGS84 map projection (azimuthal equidistant, lib/geo).

Each PX4 instance's local frame is anchored at its own EKF origin (where it
booted), so two vehicles started 10 m apart both report LOCAL_POSITION_NED
near (0, 0, 0) while their GLOBAL_POSITION_INT differ.  This module turns the
emulator's shared "world" NED offsets into the lat/lon PX4 would report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6371000.0  # CONSTANTS_RADIUS_OF_EARTH in PX4


@dataclass(frozen=True)
class GeoPoint:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL


# PX4 SITL's default home (PX4_HOME_LAT/LON/ALT in the SITL startup scripts).
PX4_SITL_HOME = GeoPoint(47.397742, 8.545594, 488.0)


class LocalProjection:
    """Projection around a reference point, as PX4's MapProjection."""

    def __init__(self, ref: GeoPoint) -> None:
        self.ref = ref
        self._lat0 = math.radians(ref.lat_deg)
        self._lon0 = math.radians(ref.lon_deg)
        self._sin_lat0 = math.sin(self._lat0)
        self._cos_lat0 = math.cos(self._lat0)

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north_m, east_m) of a lat/lon relative to the reference."""
        lat = math.radians(lat_deg)
        dlon = math.radians(lon_deg) - self._lon0
        sin_lat, cos_lat, cos_dlon = math.sin(lat), math.cos(lat), math.cos(dlon)
        arg = max(-1.0, min(1.0, self._sin_lat0 * sin_lat + self._cos_lat0 * cos_lat * cos_dlon))
        c = math.acos(arg)
        k = c / math.sin(c) if abs(c) > 1e-12 else 1.0
        north = k * (self._cos_lat0 * sin_lat - self._sin_lat0 * cos_lat * cos_dlon) * EARTH_RADIUS_M
        east = k * cos_lat * math.sin(dlon) * EARTH_RADIUS_M
        return north, east

    def to_global(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(lat_deg, lon_deg) of a local north/east offset."""
        x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
        c = math.hypot(x, y)
        if c < 1e-15:
            return self.ref.lat_deg, self.ref.lon_deg
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * self._sin_lat0 + x * sin_c * self._cos_lat0 / c)
        lon = self._lon0 + math.atan2(y * sin_c, c * self._cos_lat0 * cos_c - x * self._sin_lat0 * sin_c)
        return math.degrees(lat), math.degrees(lon)
