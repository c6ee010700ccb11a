"""``EmulatedFleet``: N emulated PX4s on free ports in a child process, for tests and scripts.

::

    async with EmulatedFleet(count=3) as fleet:        # or: with EmulatedFleet(count=3) as fleet:
        await sdk.add_any_connection(fleet[0].mavsdk_url)
        ...

Every port is free when chosen (``sim.ports``), so fleets run side by side, under
pytest-xdist and next to a ``fleet-sim`` on PX4's fixed ports. The vehicles run in their own
process (no GIL or event loop shared with the code under test) which stops when the fleet is
left, and also by itself when this process dies (see :mod:`sim.testkit.process`).
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import asdict
from pathlib import Path

from sim.emulator import GeoPoint, NoiseConfig, WindConfig
from sim.emulator.scenario import load_setup
from sim.ports import free_udp_block

from .handle import Vec3, VehicleHandle
from .process import ChildError, ChildProcess, Service

__all__ = ["EmulatedFleet"]

BIND_ATTEMPTS = 3  # a port chosen free can be taken before the child binds it: choose again


class EmulatedFleet(Service):
    """N PX4-SITL-style vehicles (sysid i+1) with free ports; ``fleet[i]`` is a VehicleHandle.

    count: vehicles (default: the scenario's, else 1). scenario: a scenario TOML file; vehicle
    i stands on the ground below its start, in the scenario's shared NED frame, and the
    scenario's seed, ``[environment]`` (wind, gusts, noise) and PX4 speed limits for its
    ``v_max`` (:func:`sim.emulator.scenario.speed_limits`) apply; without one, vehicle i
    stands 3 m north of vehicle i-1, as PX4's multi-vehicle SITL spawns them. params: PX4
    parameters for every vehicle (``{"COM_OBL_RC_ACT": 5}``; they win over the scenario's).
    wind, noise, seed: override the scenario's. gcs: also open each vehicle's GCS link (to
    ``fleet[i].gcs_port``).
    log_dir: where the emulator's log goes (default: a temp dir).
    """

    def __init__(self, count: int | None = None, scenario: str | Path | None = None,
                 params: Mapping[str, float] | None = None, wind: WindConfig | None = None,
                 noise: NoiseConfig | None = None, seed: int | None = None, gcs: bool = True,
                 home: GeoPoint | None = None, log_dir: str | Path | None = None) -> None:
        setup = load_setup(scenario) if scenario is not None else None
        starts: list[Vec3] | None = setup.starts_ned_m if setup is not None else None
        if count is None:
            count = len(starts) if starts else 1
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise ValueError(f"count must be a whole number >= 1, got {count!r}")
        if starts is not None and len(starts) < count:
            raise ValueError(f"count={count} but {scenario} places only {len(starts)} vehicles")
        for name, value in (params or {}).items():
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"params[{name!r}] must be a finite number, got {value!r}")
        if setup is not None:
            wind = wind if wind is not None else setup.wind
            noise = noise if noise is not None else setup.noise
            seed = seed if seed is not None else setup.seed
        self.count = count
        self._settings = {
            "count": count, "starts_ned_m": None if starts is None else starts[:count],
            "params": {**(setup.params if setup is not None else {}), **dict(params or {})},
            "wind": None if wind is None else asdict(wind),
            "noise": None if noise is None else asdict(noise),
            "seed": seed or 0, "home": None if home is None else [home.lat_deg, home.lon_deg, home.alt_m],
        }
        self._gcs = gcs
        self._log_dir = Path(log_dir) if log_dir is not None else None
        self._control: ChildProcess | None = None
        self.vehicles: list[VehicleHandle] = []

    @property
    def log_path(self) -> Path | None:
        """The emulator's log (warnings and what it refused), once started."""
        return None if self._control is None else self._control.log_path

    @property
    def pid(self) -> int | None:
        """The emulator process, while it runs."""
        return None if self._control is None else self._control.pid

    # ---- lifecycle --------------------------------------------------------------------
    def start(self, timeout_s: float = 20.0) -> list[VehicleHandle]:
        """Start the emulator; returns once every vehicle's links are bound."""
        if self._control is not None:
            raise RuntimeError("this EmulatedFleet is already running")
        log_dir = self._log_dir or Path(tempfile.mkdtemp(prefix="emulated-fleet-"))
        error: ChildError | None = None
        for _ in range(BIND_ATTEMPTS):
            ports = self._free_ports()
            control = ChildProcess("emulator", "sim.testkit.vehicle_server",
                                   [json.dumps({**self._settings, "ports": ports})],
                                   log_dir / "emulator.log")
            try:
                ready = control.start(timeout_s)
            except ChildError as exc:
                error = exc
                if "cannot bind" in str(exc):
                    continue
                raise
            self._control = control
            self.vehicles = [VehicleHandle(control, i, ports["api_remote"] + i,
                                           ports["gcs_remote"] if self._gcs else None,
                                           tuple(v["start_ned_m"]))  # type: ignore[arg-type]
                             for i, v in enumerate(ready["vehicles"])]
            return self.vehicles
        raise ChildError(f"no free ports after {BIND_ATTEMPTS} attempts: {error}")

    def stop(self) -> None:
        """Stop the emulator (idempotent)."""
        control, self._control = self._control, None
        if control is not None:
            control.stop()

    def _free_ports(self) -> dict[str, int | None]:
        n = self.count
        return {"api_bind": free_udp_block(n), "api_remote": free_udp_block(n),
                "gcs_bind": free_udp_block(n) if self._gcs else None,
                "gcs_remote": free_udp_block(1) if self._gcs else 0}

    # ---- the vehicles -------------------------------------------------------------------
    def __getitem__(self, index: int) -> VehicleHandle:
        return self.vehicles[index]

    def __iter__(self) -> Iterator[VehicleHandle]:
        return iter(self.vehicles)

    def __len__(self) -> int:
        return len(self.vehicles)

    def __repr__(self) -> str:
        state = f"pid {self.pid}" if self._control is not None else "stopped"
        return f"EmulatedFleet(count={self.count}, {state})"
