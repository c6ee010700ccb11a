"""``EmulatedFleet``: N emulated PX4s on free ports in a child process, for tests and scripts;
with ``backend="px4-sitl"``, N real PX4 SITL instances instead (:mod:`sim.testkit.px4_backend`).

::

    async with EmulatedFleet(count=3) as fleet:        # or: with EmulatedFleet(count=3) as fleet:
        await sdk.add_any_connection(fleet[0].mavsdk_url)
        ...

Every port is free when chosen (``sim.ports``), so fleets run side by side, under
pytest-xdist and next to a ``fleet-sim`` on PX4's fixed ports. The vehicles run in their own
process (no GIL or event loop shared with the code under test) which stops when the fleet is
left, and also by itself when this process dies (see :mod:`sim.testkit.process`).

The ``px4-sitl`` backend runs PX4's own ``px4`` (``sim.px4sitl``) on PX4's fixed ports: the
first free instances i (others' PX4s keep theirs), sysid i + 1, ``mavsdk_url``
``udpin://0.0.0.0:14540+i``. Its handles (:class:`~sim.testkit.px4_backend.Px4VehicleHandle`)
offer the connection and ``kill()``; ``truth()``, ``param()`` and the fault switches raise
``EmulatorOnly``, and wind, noise or a seed (PX4's SIH has its own) raise ValueError.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import asdict
from pathlib import Path

from sim.emulator import GeoPoint, NoiseConfig, WindConfig
from sim.emulator.fleet import SITL_SPACING_M
from sim.emulator.scenario import load_setup
from sim.emulator.traffic import TrafficConfig
from sim.ports import free_udp_block

from .handle import Vec3, VehicleHandle
from .process import ChildError, ChildProcess, Service
from .px4_backend import Px4SitlVehicles

__all__ = ["BACKENDS", "EmulatedFleet"]

#: ``emulator``: our PX4 emulator (truth and fault injection); ``px4-sitl``: real PX4 SITL.
BACKENDS = ("emulator", "px4-sitl")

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
    adsb: every vehicle's receiver hears the scenario's obstacles as ADS-B aircraft (PX4's
    ADSB_VEHICLE on its links; docs/adsb.md) with these settings; they sit at their starts
    until :meth:`start_traffic` gives scenario t = 0 (emulator only; needs ``scenario``).
    backend: ``"emulator"`` (default) or ``"px4-sitl"``: real PX4 SITL from ``px4_sitl_dir``
    (default ``$PX4_SITL_DIR``; ``sim.px4sitl.Px4SitlError`` says how to get PX4 if absent),
    one instance per vehicle on PX4's own ports, spawned below its start; the handles offer
    the connection, truth and faults raise ``EmulatorOnly`` (see the module's docstring).
    """

    def __init__(self, count: int | None = None, scenario: str | Path | None = None,
                 params: Mapping[str, float] | None = None, wind: WindConfig | None = None,
                 noise: NoiseConfig | None = None, seed: int | None = None, gcs: bool = True,
                 home: GeoPoint | None = None, log_dir: str | Path | None = None,
                 backend: str = "emulator", px4_sitl_dir: str | Path | None = None,
                 adsb: TrafficConfig | None = None) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        if backend == "px4-sitl" and (wind is not None or noise is not None or seed is not None):
            raise ValueError("wind, noise and seed are the emulator's; real PX4 SITL (SIH) has "
                             "its own: use backend=\"emulator\" for them")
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
        if backend == "px4-sitl" and setup is not None and (setup.wind or setup.noise):
            raise ValueError(f"{scenario}: its [environment] (wind, noise) is the emulator's; "
                             "real PX4 SITL (SIH) cannot fly it: use backend=\"emulator\"")
        if adsb is not None and (backend != "emulator" or scenario is None):
            raise ValueError("adsb traffic is the emulator's and flies a scenario's obstacles: "
                             "give scenario= and backend=\"emulator\"")
        if adsb is not None:
            adsb.check()
        self.backend = backend
        self._px4: Px4SitlVehicles | None = None
        if backend == "px4-sitl":
            self._px4 = Px4SitlVehicles(
                count, px4_sitl_dir,
                starts[:count] if starts is not None else
                [(SITL_SPACING_M * i, 0.0, 0.0) for i in range(count)],
                {**(setup.params if setup is not None else {}), **dict(params or {})},
                home, Path(log_dir) if log_dir is not None else None)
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
            "adsb": None if adsb is None else {**asdict(adsb), "scenario": str(scenario)},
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
    def start(self, timeout_s: float | None = None) -> list[VehicleHandle]:
        """Start the emulator (returns once every vehicle's links are bound; timeout 20 s), or
        the real PX4s (once every one is ready for takeoff; 90 s, all at once)."""
        if self._control is not None or (self._px4 is not None and self._px4.fleet is not None):
            raise RuntimeError("this EmulatedFleet is already running")
        if self._px4 is not None:
            self.vehicles = list(self._px4.start(90.0 if timeout_s is None else timeout_s))
            return self.vehicles
        timeout_s = 20.0 if timeout_s is None else timeout_s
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
        """Stop the emulator or the PX4s (idempotent)."""
        if self._px4 is not None:
            self._px4.stop()
        control, self._control = self._control, None
        if control is not None:
            control.stop()

    def _free_ports(self) -> dict[str, int | None]:
        n = self.count
        return {"api_bind": free_udp_block(n), "api_remote": free_udp_block(n),
                "gcs_bind": free_udp_block(n) if self._gcs else None,
                "gcs_remote": free_udp_block(1) if self._gcs else 0}

    def start_traffic(self, t0_s: float) -> None:
        """The ADS-B traffic's scenario clock: t = 0 at wall-clock ``t0_s`` (your mission's go)."""
        if self._control is None or self._settings.get("adsb") is None:
            raise RuntimeError("start_traffic needs a running EmulatedFleet made with adsb=")
        self._control.request(op="traffic_go", t0_s=float(t0_s))

    # ---- the vehicles -------------------------------------------------------------------
    def __getitem__(self, index: int) -> VehicleHandle:
        return self.vehicles[index]

    def __iter__(self) -> Iterator[VehicleHandle]:
        return iter(self.vehicles)

    def __len__(self) -> int:
        return len(self.vehicles)

    def __repr__(self) -> str:
        if self._px4 is not None:
            state = "running" if self._px4.fleet is not None else "stopped"
            return f"EmulatedFleet(count={self.count}, backend='px4-sitl', {state})"
        state = f"pid {self.pid}" if self._control is not None else "stopped"
        return f"EmulatedFleet(count={self.count}, {state})"
