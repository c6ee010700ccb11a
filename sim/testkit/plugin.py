"""The pytest plugin (entry point ``pytest11``): emulated PX4s, a Zenoh router, live flights.

Installed with the package (``pip install formation-companion[testing]``); a test names a
fixture and gets a real service on free loopback ports, stopped at teardown, also when the
test fails or the run is interrupted:

- ``px4_vehicles(count=1, scenario=None, params=None, **settings)`` -> list of
  :class:`~sim.testkit.VehicleHandle` (settings: ``wind``, ``noise``, ``seed``, ``gcs``,
  ``home``, ``backend``, ``px4_sitl_dir``, as :class:`~sim.testkit.EmulatedFleet`). Call it
  more than once for separate fleets. ``backend="px4-sitl"``: real PX4 SITL
  (``px4_sitl_dir`` or ``$PX4_SITL_DIR``).
- ``zenoh_router`` -> a running :class:`~sim.testkit.ZenohRouter` (``.endpoint``).
- ``fleet_flight(scenario, **run_options)`` -> :class:`~sim.testkit.FlightResult` of a whole
  live flight (``fleet-sim run``), written under the test's ``tmp_path``.

Heavy imports (MAVSDK, Zenoh, the runner) happen only when a fixture is used.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from .flight import FlightResult
    from .handle import VehicleHandle
    from .router import ZenohRouter

__all__ = ["fleet_flight", "px4_vehicles", "zenoh_router"]


@pytest.fixture
def px4_vehicles(tmp_path: Path) -> Iterator[Callable[..., list[VehicleHandle]]]:
    """Factory: ``px4_vehicles(count=1, scenario=None, params=None, backend="emulator")``
    starts emulated PX4s (``backend="px4-sitl"``: real PX4 SITL instances)."""
    from .fleet import EmulatedFleet

    fleets: list[EmulatedFleet] = []

    def start(count: int | None = None, scenario: str | Path | None = None,
              params: dict[str, float] | None = None, **settings: Any) -> list[VehicleHandle]:
        fleet = EmulatedFleet(count, scenario, params, log_dir=tmp_path / f"px4_vehicles{len(fleets)}",
                              **settings)
        fleets.append(fleet)
        return fleet.start()

    try:
        yield start
    finally:
        for fleet in fleets:
            fleet.stop()


@pytest.fixture
def zenoh_router(tmp_path: Path) -> Iterator[ZenohRouter]:
    """A Zenoh router on a free port: connect to ``zenoh_router.endpoint``."""
    from .router import ZenohRouter

    router = ZenohRouter(log_dir=tmp_path)
    router.start()
    try:
        yield router
    finally:
        router.stop()


@pytest.fixture
def fleet_flight(tmp_path: Path) -> Callable[..., FlightResult]:
    """Factory: ``fleet_flight(scenario, **run_options)`` flies it live and returns the result.

    run_options are :class:`sim.runner.RunOptions` fields (``avoidance=False``,
    ``emulator_params={...}``, ``extra_time_s``...). Outputs: ``tmp_path/flightN/``.
    """
    from sim.runner import RunOptions

    from .flight import fly_scenario

    flights = 0

    def fly(scenario: Any, **run_options: Any) -> FlightResult:
        nonlocal flights
        flights += 1
        return fly_scenario(scenario, tmp_path / f"flight{flights}", RunOptions(**run_options))

    return fly
