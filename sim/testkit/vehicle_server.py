"""``python -m sim.testkit.vehicle_server CONFIG_JSON``: an emulated fleet behind a control pipe.

The parent (:class:`sim.testkit.EmulatedFleet`) passes the fleet's settings as one JSON
argument and then drives the vehicles with line-JSON requests (:mod:`sim.testkit.child`):
``{"op": "state", "vehicle": i}`` reads the emulator's truth for vehicle i, ``{"op": "param",
"vehicle": i, "name": ...}`` a parameter, and ``{"op": "fault", "vehicle": i, "call": NAME,
"args": {...}}`` calls ``vehicle.faults.NAME(**args)``, the emulator's own fault API (the one
``fleet-sim vehicles --fault`` drives), which checks the arguments and applies the fault at
the vehicle's next physics step; the reply waits for that step, so what the test does next
already sees the fault. The vehicles run on this process's event loop exactly as
under ``fleet-sim vehicles``.

Why not ``fleet-sim vehicles --control-stdin``: a test also needs the emulator's truth, a
reply that says why a request was refused, and an emulator that stops when its test process
dies (stdin closing), which a command-line tool running beside a user has no reason to do.
"""

from __future__ import annotations

import asyncio
import json
import logging
import sys
from typing import Any

from sim.emulator import Fleet, GeoPoint, NoiseConfig, PortBases, Vehicle, WindConfig
from sim.emulator.faults import Faults
from sim.emulator.geo import PX4_SITL_HOME

from .child import reply_line, serve

__all__ = ["FAULT_CALLS", "build_fleet", "main", "vehicle_state"]

#: The fault switches a request may call: every public method of the emulator's Faults.
FAULT_CALLS = frozenset(n for n in vars(Faults) if not n.startswith("_") and n != "apply_pending")


def build_fleet(config: dict[str, Any]) -> Fleet:
    """The Fleet the parent asked for (ValueError/TypeError name what is wrong)."""
    ports = config["ports"]
    wind = config.get("wind")
    noise = config.get("noise")
    home = config.get("home")
    kwargs: dict[str, Any] = {}
    if home is not None:
        kwargs["home"] = GeoPoint(*home)
    if config.get("adsb") is not None:
        from companion.scenario import load_scenario
        from sim.emulator.traffic import Traffic, TrafficConfig

        adsb = dict(config["adsb"])
        kwargs["traffic"] = Traffic(load_scenario(adsb.pop("scenario")),
                                    kwargs.get("home", PX4_SITL_HOME), TrafficConfig(**adsb))
    return Fleet(int(config["count"]),
                 PortBases(ports["api_bind"], ports["api_remote"], ports.get("gcs_bind"),
                           ports["gcs_remote"]),
                 config.get("starts_ned_m"),
                 params=config.get("params") or {},
                 wind=None if wind is None else WindConfig(**{k: tuple(v) if isinstance(v, list) else v
                                                              for k, v in wind.items()}),
                 noise=None if noise is None else NoiseConfig(**noise),
                 seed=int(config.get("seed", 0)),
                 **kwargs)


def vehicle_state(v: Vehicle) -> dict[str, Any]:
    """What the emulator knows to be true, for a test to compare with what its code saw."""
    return {
        "sysid": v.sysid,
        "world_position_ned_m": list(v.world_pos_ned_m),
        "velocity_ned_mps": list(v.body.vel_ned_mps),
        "mode": v.mode.name,
        "armed": v.armed,
        "failsafe": v.failsafe,
        "landed": v.landed,
        "battery_remaining": v.battery.remaining,
        "battery_warning": v.battery_warning,
        "gps_ok": v.gps_ok,
        "position_valid": v.position_valid(),
        "wind_ned_mps": list(v.wind.mean_ned_mps),
        "boots": v.boots,
    }


class Requests:
    """Answers the parent's requests against one running Fleet."""

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet

    def __call__(self, request: dict[str, Any]) -> Any:
        op = request.get("op")
        if op == "traffic_go":
            if self.fleet.traffic is None:
                raise ValueError("this fleet has no ADS-B traffic (EmulatedFleet(adsb=...))")
            self.fleet.traffic.go(float(request.get("t0_s")))  # type: ignore[arg-type]
            return None
        vehicle = self._vehicle(request.get("vehicle"))
        if op == "state":
            return vehicle_state(vehicle)
        if op == "param":
            name = request.get("name")
            if name not in vehicle.params:
                raise ValueError(f"unknown PX4 parameter {name!r}")
            return vehicle.params[name]
        if op == "fault":
            call = request.get("call")
            if call not in FAULT_CALLS:
                raise ValueError(f"no fault {call!r}; the emulator has {sorted(FAULT_CALLS)}")
            args = request.get("args") or {}
            if not isinstance(args, dict):
                raise ValueError("fault args are a JSON object of keyword arguments")
            getattr(vehicle.faults, call)(**args)
            return self._next_step()
        raise ValueError(f"unknown op {op!r}")

    async def _next_step(self) -> None:
        """Return once the clock has stepped every vehicle again (queued faults are applied)."""
        queued_at = self.fleet.steps
        while self.fleet.steps <= queued_at:
            await asyncio.sleep(self.fleet.physics_dt_s / 2)

    def _vehicle(self, index: object) -> Vehicle:
        if not isinstance(index, int) or not 0 <= index < len(self.fleet.vehicles):
            raise ValueError(f"no vehicle {index!r}: this fleet has instances 0..{len(self.fleet.vehicles) - 1}")
        return self.fleet.vehicles[index]


async def _run(fleet: Fleet) -> None:
    async with fleet:
        vehicles = [{"start_ned_m": list(v.config.start_ned_m), "describe": line}
                    for v, line in zip(fleet.vehicles, fleet.describe())]
        await serve({"vehicles": vehicles}, Requests(fleet))


def main(argv: list[str] | None = None) -> int:
    """0 after a clean stop; 2 (with an ``error`` line) for bad settings or busy ports."""
    args = sys.argv[1:] if argv is None else argv
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        fleet = build_fleet(json.loads(args[0]))
    except (IndexError, KeyError, TypeError, ValueError) as exc:
        reply_line({"error": f"bad fleet settings: {type(exc).__name__}: {exc}"})
        return 2
    try:
        asyncio.run(_run(fleet))
    except OSError as exc:
        reply_line({"error": f"cannot bind: {exc}", "busy": True})
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
