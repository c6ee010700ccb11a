"""The two backends the conformance suite runs against: the emulator and real PX4 SITL.

Either is one vehicle with system id ``sysid`` whose onboard (API) link a client reaches at
``mavsdk_url`` (MAVSDK) or ``pymavlink_url`` (pymavlink). Use one client at a time: both listen
on the one port the vehicle sends to. ``gcs_master`` is its GCS link for a ground station
(pymavlink/MAVProxy syntax): PX4 SITL's binds 18570+i and sends to 14550, which every PX4 on the
machine shares, so a ground station sends to 18570+i from a port of its own and PX4 answers there
(it locks onto the first peer, for its lifetime: one ground station per vehicle); the emulator's,
opened only with ``gcs=True``, sends to a free port of its own, where the ground station listens.

PX4 SITL's ports are fixed by its instance number, and only instances 0-9 have ports of their
own (sim.px4sitl), so the suite takes the highest free one (9 down), leaving the low numbers to
the runner and the testkit, which count up from 0.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from sim.px4sitl import MAX_INSTANCES, Px4Instance, Px4SitlError, bound_ports
from sim.testkit import EmulatedFleet

BACKENDS = ("emulator", "px4-sitl")
PX4_READY_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Vehicle:
    backend: str
    sysid: int
    mavsdk_url: str
    pymavlink_url: str
    log_path: Path | None = None
    gcs_master: str | None = None


@contextlib.contextmanager
def _px4(sitl_dir: str | Path, params: Mapping[str, float]) -> Iterator[Vehicle]:
    work = Path(tempfile.mkdtemp(prefix="conformance-px4-"))
    errors = []
    for instance in range(MAX_INSTANCES - 1, -1, -1):
        px4 = Px4Instance(sitl_dir, instance, work / f"px4-{instance}", params=dict(params))
        try:
            px4.check_ports()
        except Px4SitlError as exc:
            errors.append(str(exc))
            continue
        px4.start(ready_timeout_s=PX4_READY_TIMEOUT_S)
        try:
            yield Vehicle("px4-sitl", px4.system_id, px4.mavsdk_url, px4.pymavlink_url, px4.log_path,
                          f"udpout:127.0.0.1:{bound_ports(instance)['gcs']}")
        finally:
            px4.stop()
        return
    raise Px4SitlError("no PX4 SITL instance 0-9 has free ports: " + "; ".join(errors))


@contextlib.contextmanager
def _emulator(params: Mapping[str, float], gcs: bool) -> Iterator[Vehicle]:
    with EmulatedFleet(count=1, params=dict(params), gcs=gcs) as fleet:
        v = fleet[0]
        yield Vehicle("emulator", 1, v.mavsdk_url, v.pymavlink_url, fleet.log_path,
                      None if v.gcs_port is None else f"udpin:127.0.0.1:{v.gcs_port}")


@contextlib.contextmanager
def start_backend(backend: str, sitl_dir: str | Path | None = None,
                  params: Mapping[str, float] | None = None, gcs: bool = False) -> Iterator[Vehicle]:
    """One fresh vehicle on the given backend, stopped on exit. params: PX4 parameters set at
    start (PX4: PX4_PARAM_<NAME> in its environment; the emulator: its parameter table). gcs:
    the emulator opens its GCS link too (PX4 SITL always has one)."""
    if backend == "emulator":
        with _emulator(params or {}, gcs) as v:
            yield v
    elif backend == "px4-sitl":
        if sitl_dir is None:
            raise ValueError("backend px4-sitl needs sitl_dir")
        with _px4(sitl_dir, params or {}) as v:
            yield v
    else:
        raise ValueError(f"unknown backend {backend!r}; one of {BACKENDS}")


def mavsdk_configuration() -> object:
    """MAVSDK as a ground station (sysid 245, compid 190, MAVSDK's GCS defaults)."""
    from mavsdk.asyncio import ComponentType, Configuration

    return Configuration.create_with_component_type(ComponentType.GROUND_STATION)
