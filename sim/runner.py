"""``fleet-sim run``: the full emulated formation flight, every part a process of its own.

Children, each started through :mod:`sim.tether` (it gets SIGTERM when this process dies, even
by SIGKILL) and in its own process group: a Zenoh router (``fleet-sim router``), one emulator
(every vehicle, placed on the ground below its scenario start) or, with ``--px4-sitl DIR``,
one real PX4 SITL instance per vehicle (:mod:`sim.px4sitl`: instance = vehicle id, spawned on
the ground below its start, on PX4's own ports 14580+i / 14540+i), one ``companion run`` per
vehicle, and mission control (``fleet-sim mission``: obstacle tracks, the mission go, the
recording ``flight.mcap``, ``summary.json`` and ``live.json``). Nothing of the flight lives in
this process, so killing or restarting any one part leaves the others flying: the companions
and mission control are peers of the router and rejoin it when it comes back.

This process only watches: it hears the bus as one more peer (states, decisions and the go,
for the fault schedule of tests and for callers), notices children that die unexpectedly, and
at the end stops everything (SIGTERM to each group, SIGKILL after a grace) and adds the
children's exit codes and its own faults to ``live.json`` and ``summary.json``. SIGTERM,
SIGHUP and SIGINT stop a flight the same way: mission control writes the outputs with the
reason, the companions stop offboard (PX4 holds), nothing is orphaned.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import msgspec
import numpy as np
import zenoh

from companion import pki
from companion.bus import Keys, zenoh_config
from companion.config import REPLAY_PREFIX, ConfigError, FleetInfo, ZenohSettings
from companion.plausibility import Plausibility
from companion.scenario import Scenario, ScenarioError, save_scenario
from companion.schema import BadPayload, DecisionMsg, MissionCommand, MissionGo, VehicleState, decode
from companion.security import role_settings

from .airframe import AIRFRAMES, airframe_of, with_response_model
from .emulator.geo import GeoPoint, LocalProjection
from .emulator.scenario import speed_limits
from .mission import READY_TIMEOUT_S
from .ports import free_tcp_port, free_udp_block
from .px4sitl import MAX_INSTANCES, Px4Fleet, Px4SitlError, find_px4_sitl
from .router import STOP_SIGNALS
from .tether import Lifeline, tethered

__all__ = ["PACKED_VEHICLES_PER_PROCESS", "RunOptions", "LiveRun", "run_live", "RunnerStopped"]

STOP_GRACE_S = 8.0
#: The 95 % bound of a filtered ADS-B track's 3D error per metre of noise per axis: the
#: companion's filter (``[adsb] position_gain`` 0.3) keeps sqrt(0.3 / 1.7) = 0.42 of the noise
#: per axis, and 2.8 standard deviations bound 95 % of a 3D Gaussian error: 0.42 x 2.8 = 1.2.
ADSB_FILTERED_ERROR = 1.2
#: ``[adsb] time_error_s`` of the emulated chain (the default, 0.6 s, is a real ADS-B Out's
#: uncompensated latency bound): the emulator broadcasts each position as of its sending, so
#: what is left is the forwarding, the receipt's stamp on a loaded host and the vehicles' own
#: response. Not a measured latency: twice the smallest value (0.1 s) with which every
#: offline flight of benchmarks/adsb_intruder.toml on the crisp airframe through the filter
#: cleared (10 seeds, 1 Hz, 5 m noise; benchmarks/bench_adsb.out.txt).
ADSB_TIME_ERROR_S = 0.2
#: Mission control writes the summary and figures after its SIGTERM: allow it this long.
MISSION_GRACE_S = 60.0
#: Mission control has this long after the flight's end (or the ready timeout) to exit.
MISSION_SLACK_S = 120.0
ROUTER_START_S = 15.0
MAX_VEHICLE_ID = 254
#: Every peer of a flight listens on loopback (a free port each), so the router can introduce
#: them to each other with addresses that work on this machine (and in a network namespace).
LOOPBACK_ANY = "tcp/127.0.0.1:0"
#: The companion packing that flies most vehicles on this 2-core machine (README "How many
#: vehicles fit"): what ``bench_fleet.py`` flies. ``fleet-sim run`` and the API default to one
#: vehicle per process, as on an airframe, so that a crash or a kill stays one vehicle's.
PACKED_VEHICLES_PER_PROCESS = 16


class RunnerStopped(Exception):
    """SIGTERM or SIGHUP reached the runner (SIGINT raises KeyboardInterrupt as usual)."""


@dataclass
class RunOptions:
    obstacle_rate_hz: float = 20.0
    #: Added obstacle-track delay; None: the scenario's comm_delay_s.
    obstacle_delay_s: float | None = None
    avoidance: bool | None = None
    show: bool = False
    #: (scenario time s, action(runner)) pairs, run once each: fault injection for tests.
    schedule: list[tuple[float, Callable[[LiveRun], None]]] = field(default_factory=list)
    #: Extra [control] / [mission] keys for every companion.
    control: dict[str, Any] = field(default_factory=dict)
    mission: dict[str, Any] = field(default_factory=dict)
    #: Keep flying (and recording) this long after the scenario's duration_s.
    extra_time_s: float = 0.0
    #: PX4 parameter overrides for every emulated vehicle (e.g. COM_OBL_RC_ACT).
    emulator_params: dict[str, float] = field(default_factory=dict)
    ready_timeout_s: float = READY_TIMEOUT_S
    #: Fly on a plain TCP bus without credentials or access control (warned at start).
    insecure: bool = False
    #: Join the Zenoh router already running there (another fleet's airspace) instead of
    #: starting one of our own; None: our own router on a free port.
    connect: str | None = None
    #: Vehicles flown by one companion process (each still its own MAVSDK link and daemon).
    vehicles_per_process: int = 1
    #: With ``connect`` (secured): the airspace's authority (``ca.pem``, ``ca.key``); this
    #: flight's credentials are issued from it (one authority per airspace).
    pki: Path | None = None
    #: The other fleets this flight hears and avoids (``[fleet] admit``; in an airspace also
    #: let in by the access control); every other fleet's traffic is refused and counted.
    admit: list[str] = field(default_factory=list)
    #: Keep every vehicle state and decision the runner hears in ``LiveRun.states`` and
    #: ``.decisions`` (for tests and fault schedules that read the flight as it goes). Off by
    #: default: mission control records the whole bus, and hearing it a second time here cost
    #: the runner 9 % of a core at 16 vehicles (``bench_fleet_cpu.py``).
    hear_vehicles: bool = False
    #: A PX4 SITL folder (``sim.px4sitl.find_px4_sitl``): fly real PX4 SITL instances instead
    #: of the emulator. ``emulator_params`` then go to every PX4 (``PX4_PARAM_<NAME>``).
    px4_sitl: Path | None = None
    #: How long the PX4 instances have to print "Ready for takeoff!" (5-10 s each idle here,
    #: all started at once).
    px4_ready_timeout_s: float = 90.0
    #: How the fleet learns of the scenario's obstacles: ``scenario``, mission control's tracks
    #: on the bus; ``adsb``, only as ADS-B traffic every emulated vehicle's receiver hears
    #: (mission control publishes none; docs/adsb.md), with the ``adsb_*`` settings below.
    obstacles: str = "scenario"
    adsb_rate_hz: float = 1.0
    adsb_noise_m: float = 0.0
    adsb_drop: float = 0.0

    def check(self) -> None:
        """Joining another router secured needs that airspace's authority (ConfigError)."""
        if self.obstacles not in ("scenario", "adsb"):
            raise ConfigError(f"obstacles must be 'scenario' or 'adsb', got {self.obstacles!r}")
        if self.obstacles == "adsb" and self.px4_sitl is not None:
            raise ConfigError("--obstacles adsb: the simulated ADS-B traffic is the emulator's; "
                              "real PX4 SITL has no receiver to hear it")
        if self.pki is not None and (self.connect is None or self.insecure):
            raise ConfigError("--pki names the authority of an airspace to join: it goes with "
                              "--connect ENDPOINT, not with --insecure or a flight's own router")
        if self.connect is not None and not self.insecure and self.pki is None:
            raise ConfigError(f"--connect {self.connect}: a secured airspace admits only "
                              "credentials of its authority; give --pki DIR (its `companion pki "
                              "init` folder) or fly --insecure on a plain one")
        for name in self.admit:
            try:
                msgspec.convert({"name": name}, FleetInfo)
            except msgspec.ValidationError as exc:
                raise ConfigError(f"--admit {name!r}: {exc}; fleet names are Zenoh key chunks "
                                  "(letters, digits, '_', '.', '-')") from exc
            if name.startswith(REPLAY_PREFIX):
                raise ConfigError(f"--admit {name!r}: a replay's name; no live fleet admits one")
        if self.connect is not None and self.connect.startswith("tcp/") != self.insecure:
            raise ConfigError(f"--connect {self.connect}: a secured flight connects to a tls/ "
                              "endpoint, an --insecure one to a tcp/ endpoint")


#: Every role of a flight other than the vehicles (README "Security").
FLIGHT_ROLES = ("router", "mission", "tracker", "monitor", "replay")
#: ... and of a flight that joins another router's airspace.
AIRSPACE_ROLES = ("mission", "tracker", "monitor")


class LiveRun:
    """One live flight; use :meth:`run`, which always cleans up."""

    def __init__(self, scenario: Scenario, out_dir: Path, options: RunOptions = RunOptions()) -> None:
        options.check()
        self.scenario, self.out_dir, self.opt = scenario, Path(out_dir), options
        self.ids = [v.id for v in scenario.vehicles]
        if options.vehicles_per_process < 1:
            raise ScenarioError(f"vehicles_per_process must be at least 1, got "
                                f"{options.vehicles_per_process}")
        if max(self.ids) > MAX_VEHICLE_ID:
            raise ScenarioError(f"{scenario.name}: a live flight needs vehicle ids <= "
                                f"{MAX_VEHICLE_ID} (vehicle i is MAVLink sysid i+1) - at `$.vehicles`")
        # The fleet is named after the scenario, the same every run, so a recording's topics
        # (and a saved Foxglove layout) fit every flight of it. Parallel runs never hear each
        # other through their ports: each has its own router on a free port, multicast off.
        self.keys = Keys(scenario.name)
        self.log_dir = self.out_dir / "logs"
        self.router_port = free_tcp_port()
        self.scheme = "tcp" if options.insecure else "tls"
        self.router_endpoint = options.connect or f"{self.scheme}/127.0.0.1:{self.router_port}"
        self.listen_any = LOOPBACK_ANY.replace("tcp/", f"{self.scheme}/")
        self.pki_dir = self.out_dir / "pki"
        self._api_remote_base = free_udp_block(len(self.ids))
        self._api_bind_base = free_udp_block(len(self.ids))
        self.fleet_file = self.out_dir / "fleet.toml"
        self.scenario_path = self.out_dir / "scenario.toml"
        self.children: dict[str, subprocess.Popen[bytes]] = {}
        #: Children told on a pipe when they are stopped on purpose (``sim.tether.Lifeline``):
        #: mission control, so a SIGTERM from the kernel for our death reads as a kill.
        self._lifelines: dict[str, Lifeline] = {}
        #: What the runner heard on the bus (with ``hear_vehicles``: for the fault schedule
        #: and for tests).
        self.states: list[VehicleState] = []
        self.decisions: list[DecisionMsg] = []
        self.t0_s: float | None = None
        self.session: zenoh.Session | None = None
        #: Children that died or misbehaved unexpectedly, and signals that stopped the run.
        self.faults: list[str] = []
        #: States the runner refused as implausible (never the flight's truth).
        self.plausible = Plausibility(scenario.limits.v_max, scenario.limits.accel_max)
        self._lock = threading.Lock()
        #: The real PX4 instances (``--px4-sitl``), one per vehicle; None with the emulator.
        self.px4: Px4Fleet | None = None
        #: Vehicles left out because their PX4 did not start -> why.
        self.left_out: dict[int, str] = {}
        if options.px4_sitl is not None:
            self.px4 = self._px4_fleet(find_px4_sitl(options.px4_sitl))

    @property
    def duration_s(self) -> float:
        return self.scenario.scenario.duration_s + self.opt.extra_time_s

    # ---- where the parts are (one machine here; sim.hosts puts each on a host of its own) ------
    def mavlink_url(self, vehicle: int) -> str:
        """Where ``vehicle``'s companion hears its PX4 (SITL layout: base + i; real PX4 SITL
        on its own port 14540 + i)."""
        if self.px4 is not None:
            return next(p for p in self.px4 if p.instance == vehicle).mavsdk_url
        return f"udpin://127.0.0.1:{self._api_remote_base + vehicle}"

    def companion_zenoh(self) -> dict[str, Any]:
        """The fleet file's ``[zenoh]``. Peers link to each other directly (the router only
        introduces them: in Zenoh's peer-to-peer mode it does not forward between peers), on
        loopback locators; the top level's credentials are the monitor's (read only), so
        ``companion monitor --config fleet.toml`` just works."""
        table: dict[str, Any] = {"mode": "peer", "connect": [self.router_endpoint],
                                 "listen": [self.listen_any]}
        if self.opt.insecure:
            return {**table, "insecure": True}
        return {**table, "tls_ca": f"pki/{pki.CA_CERT}", **_credentials("monitor"),
                **({"airspace": True} if self.airspace else {})}

    def mission_bus_args(self) -> list[str]:
        """How mission control joins the bus (its credentials: :attr:`credential_args`)."""
        return ["--connect", self.router_endpoint, "--listen", self.listen_any]

    def runner_bus(self) -> ZenohSettings:
        """How this process hears the bus: as ``router`` (it made the authority: its fault
        injection may put garbage on any key); in another router's airspace as ``monitor``."""
        return self.role_bus("monitor" if self.airspace else "router")

    def role_bus(self, role: str) -> ZenohSettings:
        """A peer of this flight's bus speaking as ``role`` (with its credentials)."""
        return role_settings(None if self.opt.insecure else self.pki_dir, role, mode="peer",
                             connect=[self.router_endpoint], listen=[self.listen_any],
                             airspace=self.airspace)

    def command(self, name: str, argv: list[str]) -> list[str]:
        """The command line of child ``name`` (here: as given)."""
        return argv

    def live_extra(self) -> dict[str, Any]:
        """More for ``live.json`` (here: nothing)."""
        return {}

    # ---- files -------------------------------------------------------------------------
    def flown_limits(self) -> Any:
        """The scenario's limits, with the selection's model of the response of the airframe
        the vehicles fly (real PX4 SITL: its SIH quadcopter; the emulator: the airframe its
        parameters make) unless the scenario sets one (docs/airframe-response.md)."""
        airframe = (AIRFRAMES["sih-fit"] if self.opt.px4_sitl is not None
                    else airframe_of(self.opt.emulator_params))
        if airframe is None:
            return self.scenario.limits
        return with_response_model(self.scenario, airframe).limits

    def write_files(self) -> None:
        s = self.scenario
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.log_dir.mkdir(exist_ok=True)
        save_scenario(s, self.scenario_path)  # what was flown; the emulator places vehicles by it
        lowest_start_alt_m = min(-v.start[2] for v in s.vehicles)
        avoidance = s.scenario.avoidance if self.opt.avoidance is None else self.opt.avoidance
        fleet = {
            "fleet": {"name": self.keys.fleet,
                      **({"admit": self.opt.admit} if self.opt.admit else {})},
            "zenoh": self.companion_zenoh(),
            # `companion mission --config OUT/fleet.toml` speaks as the mission role
            **({} if self.opt.insecure else {"operator": {"zenoh": _credentials("mission")}}),
            "control": {"rate_hz": 1.0 / s.scenario.dt_s, **self.opt.control},
            "mission": {"takeoff_alt_m": float(np.clip(lowest_start_alt_m / 2, 2.5, 10.0)),
                        "arrival_radius_m": s.scenario.arrival_radius_m,
                        "strategy": s.scenario.strategy, "avoidance": avoidance,
                        **self.opt.mission},
            "limits": {k: v for k, v in msgspec.to_builtins(self.flown_limits()).items()
                       if v is not None},
            # ADS-B carries no size and no accuracy: the operator's radius for a UAV is the
            # scenario's largest, its position error what the companion's filter leaves of
            # the broadcasts' noise (ADSB_FILTERED_ERROR per metre of noise per axis), its
            # time error the emulated chain's (ADSB_TIME_ERROR_S)
            **({"adsb": {"radius_unmanned_m": max(o.radius_m for o in s.obstacles),
                         "position_error_m": ADSB_FILTERED_ERROR * self.opt.adsb_noise_m,
                         "time_error_s": ADSB_TIME_ERROR_S}}
               if self.opt.obstacles == "adsb" and s.obstacles else {}),
            "vehicles": [{"id": v.id, "start": list(v.start), "target": list(v.target),
                          "mavlink_url": self.mavlink_url(v.id),
                          **({"formation": v.formation} if v.formation else {}),
                          **({} if self.opt.insecure else
                             {"zenoh": _credentials(f"vehicle-{v.id}")})}
                         for v in s.vehicles],
            # the scenario's routes (shapes written out on load): the companions fly them
            **({"routes": msgspec.to_builtins(s.routes)} if s.routes else {}),
            # the scenario's geofence: every companion flies it (docs/geofence.md)
            **({"fence": msgspec.to_builtins(s.fence)} if s.params().fence is not None else {}),
        }
        self.fleet_file.write_bytes(msgspec.toml.encode(fleet))

    # ---- the bus's security ------------------------------------------------------------------
    def make_credentials(self) -> None:
        """A new authority for this flight only (valid two days) and every role's credentials
        for this fleet; joining an airspace: this flight's roles issued by the airspace's
        authority for this fleet (its key stays where it is), no router or replay of its own.

        The flight's own authority is made in a private temporary folder outside OUT and its
        key deleted once every credential is issued: OUT/pki/ holds what the processes need
        (``ca.pem``, each role's certificate and key), never the key that could issue more."""
        if self.opt.pki is not None:
            try:
                for role in (*AIRSPACE_ROLES, *(f"vehicle-{i}" for i in self.ids)):
                    pki.issue(self.opt.pki, role, days=2.0, into=self.pki_dir,
                              fleet=self.keys.fleet)
            except pki.PkiError as exc:
                raise ConfigError(f"--pki {self.opt.pki}: {exc}") from exc
            return
        (self.pki_dir / pki.CA_KEY).unlink(missing_ok=True)  # an older run's, if any
        with tempfile.TemporaryDirectory(prefix="flight-authority-") as authority:
            pki.init_ca(Path(authority), self.keys.fleet, days=2.0)
            for role in (*FLIGHT_ROLES, *(f"vehicle-{i}" for i in self.ids)):
                pki.issue(Path(authority), role, days=2.0, into=self.pki_dir)

    @property
    def airspace(self) -> bool:
        """Flying in another router's airspace, secured: its access control admits every fleet."""
        return self.opt.connect is not None and not self.opt.insecure

    @property
    def credential_args(self) -> list[str]:
        admit = [arg for fleet in self.opt.admit for arg in ("--admit", fleet)]
        if self.opt.insecure:
            return ["--insecure", *admit]
        return ["--credentials", str(self.pki_dir), *(["--airspace"] if self.airspace else []),
                *admit]

    def open_role(self, role: str) -> zenoh.Session:
        """A session as ``role`` on this flight's bus (tests: an intruder's credentials)."""
        return zenoh.open(zenoh_config(self.role_bus(role), None, self.keys.fleet, self.ids,
                                       self.opt.admit))

    # ---- processes ---------------------------------------------------------------------------
    def _spawn(self, name: str, argv: list[str], stdout_to_terminal: bool = False,
               lifeline: bool = False, stdin_pipe: bool = False) -> None:
        """Start ``argv`` tethered to this process, in its own group, logging to logs/NAME.log
        (``lifeline``: with one, see :meth:`_stop_child`)."""
        log = open(self.log_dir / f"{name}.log", "ab")
        line = Lifeline() if lifeline else None
        self.children[name] = subprocess.Popen(
            tethered(self.command(name, argv)), stdout=None if stdout_to_terminal else log,
            stderr=log if stdout_to_terminal else subprocess.STDOUT,
            stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,
            start_new_session=True, pass_fds=(line.read_fd,) if line else (),
            env=line.env() if line else None)
        log.close()
        if line is not None:
            line.started()
            if name in self._lifelines:
                self._lifelines.pop(name).close()
            self._lifelines[name] = line

    def _stop_child(self, name: str) -> None:
        """SIGTERM child ``name``'s group on purpose, announced on its lifeline first."""
        if name in self._lifelines:
            self._lifelines[name].announce_stop()
        _signal(self.children[name], signal.SIGTERM)

    def start_router(self) -> None:
        """The fleet's router on ``router_endpoint`` (again, after :meth:`kill_router`)."""
        self._start_router("router", ["--listen", self.router_endpoint, "--fleet", self.keys.fleet,
                                      "--vehicles", ",".join(map(str, self.ids))])

    def _start_router(self, name: str, args: list[str]) -> None:
        """``fleet-sim router ARGS`` as child ``name``; returns once it has started."""
        log = self.log_dir / f"{name}.log"
        seen = log.read_bytes().count(b"router_started") if log.exists() else 0
        self._spawn(name, [sys.executable, "-m", "sim.cli", "router", *args,
                           *self.credential_args])
        deadline = time.time() + ROUTER_START_S
        while log.read_bytes().count(b"router_started") <= seen:
            if self.children[name].poll() is not None or time.time() > deadline:
                raise RuntimeError(f"the Zenoh router {name} did not start ({' '.join(args)}); "
                                   f"see {log}")
            time.sleep(0.05)

    def kill_router(self) -> None:
        """SIGKILL the router, as a crash: every peer loses the bus at once."""
        self._kill("router")

    def start_emulator(self) -> None:
        self._spawn("emulator", [sys.executable, "-m", "sim.emulator",
                                 "--scenario", str(self.scenario_path), "--no-gcs",
                                 "--api-bind-base", str(self._api_bind_base),
                                 "--api-remote-base", str(self._api_remote_base),
                                 "--log-level", "WARNING", *self.adsb_args(),
                                 *(f"--param={k}={v}" for k, v in self.opt.emulator_params.items())],
                    stdin_pipe=self.opt.obstacles == "adsb")

    def adsb_args(self) -> list[str]:
        """The emulator's options for ``--obstacles adsb``: the traffic waits for the go,
        which :meth:`start_traffic` tells it on its standard input."""
        o = self.opt
        if o.obstacles != "adsb":
            return []
        return ["--obstacles", "adsb", "--adsb-rate-hz", repr(o.adsb_rate_hz), "--adsb-noise-m",
                repr(o.adsb_noise_m), "--adsb-drop", repr(o.adsb_drop), "--adsb-wait-go",
                "--control-stdin"]

    def start_traffic(self, t0_s: float) -> None:
        """Tell every emulator the mission's t0: the ADS-B traffic moves from then on."""
        for name, child in self.children.items():
            if name.startswith("emulator") and child.stdin is not None:
                try:
                    child.stdin.write(f"traffic:t0={t0_s!r}\n".encode())
                    child.stdin.flush()
                except OSError as exc:
                    self.faults.append(f"{name}: could not start the ADS-B traffic: {exc}")

    # ---- real PX4 SITL (--px4-sitl) ------------------------------------------------------------
    def _px4_fleet(self, sitl_dir: Path) -> Px4Fleet:
        """Instance i for vehicle i, spawned on the ground below its start: the fleet origin
        (the companions' ``[fleet] origin``, which the fleet file leaves at its default) moved
        by the start's north/east through PX4's projection, as the emulator places its vehicles.
        The scenario's speed limits as the emulator sets them, then ``emulator_params``."""
        s = self.scenario
        if max(self.ids) >= MAX_INSTANCES:
            raise ScenarioError(f"{s.name}: --px4-sitl flies vehicle i as PX4 SITL instance i, "
                                f"and only instances 0-{MAX_INSTANCES - 1} have ports of their "
                                f"own; vehicle ids here go to {max(self.ids)} - at `$.vehicles`")
        lat0, lon0, alt0 = FleetInfo(name=self.keys.fleet).origin
        origin = LocalProjection(GeoPoint(lat0, lon0, alt0))
        spawns = [(*origin.to_global(v.start[0], v.start[1]), alt0) for v in s.vehicles]
        try:
            return Px4Fleet(sitl_dir, instances=self.ids, workdir=self.out_dir / "px4",
                            spawns=spawns, log_dir=self.log_dir,
                            params={**speed_limits(s.limits.v_max), **self.opt.emulator_params})
        except ValueError as exc:
            raise ConfigError(f"PX4 parameters: {exc}") from exc

    def start_px4(self) -> None:
        """Start every vehicle's PX4 at once and wait until they are ready for takeoff. A
        vehicle whose PX4 cannot start (a taken port, an early exit, the ready timeout) is left
        out of the flight, with a fault saying why; the others fly (RuntimeError if none can)."""
        assert self.px4 is not None
        for px4 in self.px4:  # a fresh start: PX4 keeps its parameters in its work dir
            shutil.rmtree(px4.workdir, ignore_errors=True)
        try:
            self.px4.start(self.opt.px4_ready_timeout_s, keep_going=True, api_ports=True)
        except Px4SitlError as exc:
            raise RuntimeError(str(exc)) from None
        for px4 in self.px4.running:
            self.children[f"px4_{px4.instance}"] = px4.process  # type: ignore[assignment]
        if self.px4.failed:
            self.left_out = dict(self.px4.failed)
            for vid, why in self.left_out.items():
                self.faults.append(f"vehicle {vid} left out of the flight: its PX4 SITL "
                                   f"instance did not start: {why.splitlines()[0]}")
            self.scenario = msgspec.structs.replace(
                self.scenario, vehicles=[v for v in self.scenario.vehicles
                                         if v.id not in self.left_out])
            self.ids = [v.id for v in self.scenario.vehicles]
            self.write_files()  # what is flown: mission control and the companions read these

    def companion_groups(self) -> dict[str, list[int]]:
        """Companion process name -> the vehicles it flies: ``companion_ID`` one each, or with
        ``vehicles_per_process`` K > 1 ``companions_FIRST-LAST``, K consecutive vehicles each."""
        k = self.opt.vehicles_per_process
        if k == 1:
            return {f"companion_{v}": [v] for v in self.ids}
        packs = [self.ids[i:i + k] for i in range(0, len(self.ids), k)]
        return {f"companions_{p[0]}-{p[-1]}": p for p in packs}

    def companion_of(self, vehicle: int) -> str:
        """The name of the companion process that flies ``vehicle``."""
        return next(name for name, ids in self.companion_groups().items() if vehicle in ids)

    def start_companion(self, vehicle: int) -> None:
        """(Re)start the companion process of ``vehicle`` (with its pack, if packed)."""
        name = self.companion_of(vehicle)
        ids = self.companion_groups()[name]
        which = ["--vehicle", str(ids[0])] if len(ids) == 1 else \
            ["--vehicles", ",".join(str(v) for v in ids)]
        self._spawn(name, [sys.executable, "-m", "companion.cli", "run",
                           "--config", str(self.fleet_file), *which])

    def start_mission(self) -> None:
        o = self.opt
        self._spawn("mission", [
            sys.executable, "-m", "sim.cli", "mission", str(self.scenario_path),
            *self.mission_bus_args(), *self.credential_args, "--out", str(self.out_dir),
            "--fleet", self.keys.fleet, "--obstacle-rate-hz", repr(o.obstacle_rate_hz),
            "--extra-time-s", repr(o.extra_time_s), "--ready-timeout-s", repr(o.ready_timeout_s),
            *(["--obstacle-delay-s", repr(o.obstacle_delay_s)] if o.obstacle_delay_s is not None
              else []),
            *(["--no-obstacle-tracks"] if o.obstacles == "adsb" else []),
            *(["--show"] if o.show else [])], stdout_to_terminal=o.show, lifeline=True)

    def kill_companion(self, vehicle: int) -> None:
        """SIGKILL, as a crash: no offboard stop, so the vehicle's PX4 must fail over (packed:
        every vehicle of its process)."""
        self._kill(self.companion_of(vehicle))

    def freeze_companion(self, vehicle: int) -> None:
        """SIGSTOP, as a hung process: its token stays, its states stop (packed: its process's)."""
        _signal(self.children[self.companion_of(vehicle)], signal.SIGSTOP)

    def thaw_companion(self, vehicle: int) -> None:
        _signal(self.children[self.companion_of(vehicle)], signal.SIGCONT)

    def kill_px4(self, vehicle: int) -> None:
        """SIGKILL ``vehicle``'s real PX4 (``--px4-sitl``), as a crash of the autopilot: the
        runner notes it as a fault and the other vehicles fly on."""
        _signal(self.children[f"px4_{vehicle}"], signal.SIGKILL)

    def _kill(self, name: str) -> None:
        child = self.children.pop(name)
        _signal(child, signal.SIGKILL)
        child.wait()

    def stop_all(self) -> dict[str, int | None]:
        """SIGTERM every child's group, wait, SIGKILL what is left: mission control and the
        companions first (mission control writes its outputs), then the emulator, then the
        router. A None exit code means it had to be killed."""
        codes: dict[str, int | None] = {}
        for order in range(3):
            group = [n for n in self.children if _stop_order(n) == order]
            for name in group:
                _signal(self.children[name], signal.SIGCONT)  # a frozen child must hear the TERM
                self._stop_child(name)
            deadline = time.time() + max(STOP_GRACE_S, MISSION_GRACE_S * ("mission" in group))
            for name in group:
                child = self.children[name]
                try:
                    codes[name] = child.wait(max(0.1, deadline - time.time()))
                except subprocess.TimeoutExpired:
                    _signal(child, signal.SIGKILL)
                    child.wait()
                    codes[name] = None
        self.children.clear()
        for line in self._lifelines.values():
            line.close()
        self._lifelines.clear()
        return codes

    # ---- bus (the runner only listens, and tests put garbage through its session) -----------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            payload = decode(sample.payload.to_bytes())
        except BadPayload:
            return
        with self._lock:
            if isinstance(payload, VehicleState):
                if self.plausible.check(payload) is not None:
                    return
                self.states.append(payload)
            elif isinstance(payload, DecisionMsg):
                self.decisions.append(payload)
            elif isinstance(payload, MissionGo) and self.t0_s is None:
                self.t0_s = payload.t0_s
            elif isinstance(payload, MissionCommand) and payload.action == "go" \
                    and self.t0_s is None:  # the go command comes before t0, its MissionGo after
                self.t0_s = payload.t_effective_s

    # ---- the flight ------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Fly, always clean up, and return the summary plus ``live`` (live.json)."""
        if not self.opt.insecure:
            self.make_credentials()
        self.write_files()
        # Compiled (or found in numba's cache) once here: the companions then all load the cache
        # instead of each compiling at once on a fresh install.
        from companion import kernels
        kernels.warm_up()
        restore = _stop_on_signals()
        codes: dict[str, int | None] = {}
        try:
            if self.px4 is not None:
                self.start_px4()  # first: a vehicle whose PX4 cannot start is left out
            if self.opt.connect is None:
                self.start_router()
            self.session = zenoh.open(zenoh_config(self.runner_bus(), None, self.keys.fleet,
                                                   self.ids, self.opt.admit))
            self.session.declare_subscriber(self.keys.mission, self._on_sample)
            if self.opt.obstacles == "adsb":  # the traffic's clock starts at the go's t0
                self.session.declare_subscriber(self.keys.command, self._on_sample)
            if self.opt.hear_vehicles:
                self.session.declare_subscriber(self.keys.vehicles, self._on_sample)
            if self.px4 is None:
                self.start_emulator()
                time.sleep(0.5)
            for ids in self.companion_groups().values():
                self.start_companion(ids[0])
            self.start_mission()
            self._watch()
        except (RunnerStopped, KeyboardInterrupt) as exc:
            self.faults.append(f"runner stopped by {exc or 'SIGINT'}"
                               + (f" at t = {time.time() - self.t0_s:.1f} s" if self.t0_s else
                                  " before the mission go"))
        except RuntimeError as exc:  # a part that could not start
            self.faults.append(f"runner failed: {exc}")
        finally:
            ignore_signals()  # a second Ctrl-C must not cut the cleanup short
            try:
                codes = self.stop_all()
            finally:
                if self.session is not None:
                    self.session.close()
                restore()
        return self._merge_outputs(codes)

    def _watch(self) -> None:
        """Until mission control exits: run the schedule, note children that die unasked."""
        schedule = sorted(self.opt.schedule, key=lambda item: item[0])
        reported: set[int] = set()
        go_deadline = time.time() + self.opt.ready_timeout_s + MISSION_SLACK_S
        traffic_started = self.opt.obstacles != "adsb"
        while self.children["mission"].poll() is None:
            now = time.time()
            for name, child in self.children.items():
                if name != "mission" and child.poll() is not None and id(child) not in reported:
                    reported.add(id(child))
                    when = f"t = {now - self.t0_s:.1f} s" if self.t0_s else "before the mission go"
                    self.faults.append(f"{name} exited with code {child.returncode} at {when}; "
                                       f"see logs/{name}.log")
                    if self.t0_s is None:  # the go can never come: end the flight now
                        self._stop_child("mission")
            if not traffic_started and self.t0_s is not None:
                traffic_started = True
                self.start_traffic(self.t0_s)
            while self.t0_s is not None and schedule and now - self.t0_s >= schedule[0][0]:
                schedule.pop(0)[1](self)
            end = self.t0_s + self.duration_s + MISSION_SLACK_S if self.t0_s else go_deadline
            if now > end:
                self.faults.append("mission control did not finish in time; killed")
                self._kill("mission")
                return
            time.sleep(0.05)

    def _merge_outputs(self, codes: dict[str, int | None]) -> dict[str, Any]:
        """Add exit codes and the runner's faults to what mission control wrote."""
        summary_path, live_path = self.out_dir / "summary.json", self.out_dir / "live.json"
        if not summary_path.exists():  # mission control never got to write: say why
            from .outputs import unflown_summary

            self.faults.append("mission control wrote no summary; see logs/mission.log")
            unflown_summary(self.out_dir, self.scenario.name, self.ids, [])
        summary = json.loads(summary_path.read_text())
        live = json.loads(live_path.read_text()) if live_path.exists() else {"faults": []}
        summary["faults"] = summary.get("faults", []) + self.faults
        live["faults"] = live.get("faults", []) + self.faults
        if self.px4 is not None:
            live["px4_sitl"] = {
                "dir": str(self.px4.instances[0].sitl_dir),
                "instances": {str(p.instance): {"system_id": p.system_id,
                                                "mavlink_url": p.mavsdk_url,
                                                "spawn_lat_lon_deg": [p.lat_deg, p.lon_deg],
                                                "params": p.params,
                                                "log": f"logs/px4_{p.instance}.log"}
                              for p in self.px4},
                "left_out": {str(k): v for k, v in self.left_out.items()}}
        if self.left_out:  # a vehicle that never flew did not arrive
            summary["all_arrived"] = False
            summary["left_out"] = sorted(self.left_out)
        live["exit_codes"] = codes
        live.update(self.live_extra())
        summary_path.write_text(json.dumps(summary, indent=2) + "\n")
        live_path.write_text(json.dumps(live, indent=2) + "\n")
        return {**summary, "live": live}


def _stop_order(name: str) -> int:
    """Stopped in this order: mission control and companions, emulators and PX4s, routers and
    links."""
    part = name.split("_")[0]
    return 1 if part in ("emulator", "px4") else 2 if part in ("router", "proxy") else 0


def _signal(child: subprocess.Popen[bytes], sig: int) -> None:
    try:
        os.killpg(child.pid, sig)
    except ProcessLookupError:
        pass


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _stop_on_signals() -> Callable[[], None]:
    """SIGTERM and SIGHUP raise :class:`RunnerStopped` (SIGINT: KeyboardInterrupt), so the
    flight is stopped by the same ``finally`` as Ctrl-C. Returns the undo. Only the main
    thread can install handlers; elsewhere nothing changes."""
    if not _main_thread():
        return lambda: None

    def raise_stopped(signum: int, frame: FrameType | None) -> None:
        raise RunnerStopped(signal.Signals(signum).name)

    old = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    for sig in STOP_SIGNALS:
        if sig != signal.SIGINT:
            signal.signal(sig, raise_stopped)

    def restore() -> None:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return restore


def ignore_signals() -> None:
    """Ignore further stop signals (the cleanup is under way); :func:`_stop_on_signals`'s
    undo restores them."""
    if _main_thread():
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


def run_live(scenario: Scenario, out_dir: Path, options: RunOptions = RunOptions()) -> dict[str, Any]:
    """Fly ``scenario`` live; returns the summary (plus ``live`` stats)."""
    return LiveRun(scenario, out_dir, options).run()


def _credentials(role: str) -> dict[str, str]:
    """A fleet file's [zenoh] credential keys of ``role`` (relative to the file: OUT/pki/)."""
    return {"tls_certificate": f"pki/{role}.pem", "tls_private_key": f"pki/{role}.key"}
