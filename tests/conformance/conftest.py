"""Fixtures: one vehicle per test module on each backend (emulator, real PX4 SITL).

A module shares its vehicle between its tests, which run in file order and leave it landed
and disarmed; PX4 takes 5-10 s to start, so a fresh one per test would cost minutes. The
PX4 case is marked ``px4`` (select with ``-m px4``, drop with ``-m "not px4"``) and skipped,
saying why and how to get PX4, where PX4 SITL is absent (tests/conftest.py's px4_sitl_dir).
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from .backends import Vehicle, start_backend
from .gcs import Gcs

#: Both backends, emulator first, module by module in file order (``make test``'s second
#: pytest-xdist worker takes them in that order beside the formation flights).
BACKEND_PARAMS = [pytest.param("emulator", id="emulator"),
                  pytest.param("px4-sitl", id="px4-sitl", marks=pytest.mark.px4)]


@pytest.fixture(scope="module", params=BACKEND_PARAMS)
def vehicle(request: pytest.FixtureRequest) -> Iterator[Vehicle]:
    """A fresh vehicle for this module; VEHICLE_PARAMS in the module sets PX4 parameters, and
    VEHICLE_GCS_LINK = True opens the emulator's GCS link (Vehicle.gcs_master)."""
    sitl = request.getfixturevalue("px4_sitl_dir") if request.param == "px4-sitl" else None
    params = getattr(request.module, "VEHICLE_PARAMS", {})
    gcs = bool(getattr(request.module, "VEHICLE_GCS_LINK", False))
    with start_backend(request.param, sitl, params, gcs) as v:
        yield v


@pytest.fixture
def gcs(vehicle: Vehicle) -> Iterator[Gcs]:
    """A pymavlink ground station on the module's vehicle, heard from before the test starts."""
    g = Gcs(vehicle.pymavlink_url, vehicle.sysid)
    g.wait_heartbeat()
    yield g
    g.close()
