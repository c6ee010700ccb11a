"""``fleet-sim run``: the full emulated formation flight with real processes.

One emulator process (every vehicle, placed on the ground below its scenario start), one
``companion run`` process per vehicle, and in this process a Zenoh router, the obstacle
publisher and a recorder of every state on the bus. When every vehicle hovers at its start
("ready"), the runner sends the mission go (``fleet/<fleet>/mission``, scenario t=0 = ``t0``,
repeated at 1 Hz so a restarted companion learns it too). After ``duration_s`` of scenario
time everything is stopped (also on Ctrl-C: each child runs in its own process group, which
is signalled and then killed), and the recorded states, resampled onto a 20 Hz grid from
t0, go through :func:`sim.outputs.write_outputs` exactly as ``fleet-sim offline`` does. The
whole bus is also recorded, by the monitor's recorder, into ``flight.mcap`` (with the scenario's
name, limits and duration as metadata), so ``fleet-sim report`` of it gives the same summary.

The router session is opened before any child starts only for the port; children are
started with ``subprocess`` (fork+exec), which is safe after ``zenoh.open``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

from companion import pki
from companion.bus import Keys, zenoh_config
from companion.config import ZenohSettings
from companion.plausibility import Plausibility
from companion.scenario import Scenario, save_scenario
from companion.schema import (SCHEMA_VERSION, BadPayload, DecisionMsg, MissionGo, VehicleState,
                              decode, encode)

from .metrics import Timing
from .outputs import write_outputs
from .ports import free_tcp_port, free_udp_block
from .track import Track, scenario_obstacles, time_grid, track_from_states

READY_TIMEOUT_S = 90.0
STOP_GRACE_S = 8.0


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
    #: Fly on a plain TCP bus without credentials or access control (warned at start).
    insecure: bool = False

#: Every role of a flight other than the vehicles; each opens its own session.
FLIGHT_ROLES = ("router", "mission", "tracker", "monitor", "replay")


class LiveRun:
    """One live flight; use :meth:`run`, which always cleans up."""

    def __init__(self, scenario: Scenario, out_dir: Path, options: RunOptions = RunOptions()) -> None:
        self.scenario, self.out_dir, self.opt = scenario, out_dir, options
        self.ids = [v.id for v in scenario.vehicles]
        # The fleet is named after the scenario, the same every run, so a recording's topics
        # (and a saved Foxglove layout) fit every flight of it. Parallel runs never hear each
        # other through their ports: each has its own router on a free port, multicast off.
        self.keys = Keys(scenario.name)
        self.log_dir = out_dir / "logs"
        self.router_port = free_tcp_port()
        self.api_remote_base = free_udp_block(len(self.ids))
        self.api_bind_base = free_udp_block(len(self.ids))
        self.fleet_file = out_dir / "fleet.toml"
        self.pki_dir = out_dir / "pki"
        self.scenario_path = out_dir / "scenario.toml"
        self.children: dict[str, subprocess.Popen[bytes]] = {}
        self.states: list[VehicleState] = []
        self.decisions: list[DecisionMsg] = []
        self.latest: dict[int, VehicleState] = {}
        self.bad_payloads = 0
        #: States and tracks the runner refused as implausible (never the flight's truth).
        self.plausible = Plausibility(scenario.limits.v_max, scenario.limits.accel_max)
        self.t0_s: float | None = None
        self.session: zenoh.Session | None = None
        self._lock = threading.Lock()

    @property
    def duration_s(self) -> float:
        return self.scenario.scenario.duration_s + self.opt.extra_time_s

    # ---- files -------------------------------------------------------------------------
    def write_files(self) -> None:
        s = self.scenario
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.log_dir.mkdir(exist_ok=True)
        save_scenario(s, self.scenario_path)  # what was flown; the emulator places vehicles by it
        lowest_start_alt_m = min(-v.start[2] for v in s.vehicles)
        avoidance = s.scenario.avoidance if self.opt.avoidance is None else self.opt.avoidance
        fleet = {
            "fleet": {"name": self.keys.fleet},
            "zenoh": self.bus_table(),
            "control": {"rate_hz": 1.0 / s.scenario.dt_s, **self.opt.control},
            "mission": {"takeoff_alt_m": float(np.clip(lowest_start_alt_m / 2, 2.5, 10.0)),
                        "arrival_radius_m": s.scenario.arrival_radius_m,
                        "strategy": s.scenario.strategy, "avoidance": avoidance,
                        **self.opt.mission},
            "limits": {k: v for k, v in msgspec.to_builtins(s.limits).items() if v is not None},
            "vehicles": [{"id": v.id, "start": list(v.start), "target": list(v.target),
                          "mavlink_url": f"udpin://127.0.0.1:{self.api_remote_base + v.id}",
                          **({} if self.opt.insecure else
                             {"zenoh": self._credentials(f"vehicle-{v.id}")})}
                         for v in s.vehicles],
        }
        self.fleet_file.write_bytes(msgspec.toml.encode(fleet))

    # ---- the bus's security ------------------------------------------------------------------
    def bus_table(self) -> dict[str, Any]:
        """The fleet file's [zenoh]: every endpoint on loopback; the top level's credentials are
        the monitor's (read only), so ``companion monitor --config fleet.toml`` just works.
        Companions also listen (on loopback only) so that peers link directly."""
        scheme = "tcp" if self.opt.insecure else "tls"
        table: dict[str, Any] = {"mode": "peer",
                                 "connect": [f"{scheme}/127.0.0.1:{self.router_port}"],
                                 "listen": [f"{scheme}/127.0.0.1:0"]}
        if self.opt.insecure:
            return {**table, "insecure": True}
        return {**table, "tls_ca": f"pki/{pki.CA_CERT}", **self._credentials("monitor")}

    @staticmethod
    def _credentials(role: str) -> dict[str, str]:
        return {"tls_certificate": f"pki/{role}.pem", "tls_private_key": f"pki/{role}.key"}

    def make_credentials(self) -> None:
        """A new authority for this flight only (valid two days) and every role's credentials."""
        pki.init_ca(self.pki_dir, self.keys.fleet, days=2.0, force=True)
        for role in (*FLIGHT_ROLES, *(f"vehicle-{i}" for i in self.ids)):
            pki.issue(self.pki_dir, role, days=2.0)

    def role_settings(self, role: str, **endpoints: list[str]) -> ZenohSettings:
        """Zenoh settings of one of the runner's own sessions (``mode`` / endpoints given)."""
        if self.opt.insecure:
            return ZenohSettings(insecure=True, **endpoints)
        creds = pki.credentials(self.pki_dir, role)
        return ZenohSettings(tls_ca=str(creds.ca_pem), tls_certificate=str(creds.certificate_pem),
                             tls_private_key=str(creds.private_key_pem), **endpoints)

    def open_role(self, role: str, mode: str = "client") -> zenoh.Session:
        """A session of the runner as ``role`` (mission control, tracker, monitor) via the router."""
        scheme = "tcp" if self.opt.insecure else "tls"
        settings = self.role_settings(role, connect=[f"{scheme}/127.0.0.1:{self.router_port}"])
        return zenoh.open(zenoh_config(settings, mode, self.keys.fleet, self.ids))

    # ---- processes ---------------------------------------------------------------------------
    def _spawn(self, name: str, argv: list[str]) -> None:
        log = open(self.log_dir / f"{name}.log", "ab")
        self.children[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                               stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()

    def start_emulator(self) -> None:
        self._spawn("emulator", [sys.executable, "-m", "sim.emulator",
                                 "--scenario", str(self.scenario_path), "--no-gcs",
                                 "--api-bind-base", str(self.api_bind_base),
                                 "--api-remote-base", str(self.api_remote_base),
                                 "--log-level", "WARNING",
                                 *(f"--param={k}={v}" for k, v in self.opt.emulator_params.items())])

    def start_companion(self, vehicle: int) -> None:
        self._spawn(f"companion_{vehicle}", [sys.executable, "-m", "companion.cli", "run",
                                             "--config", str(self.fleet_file),
                                             "--vehicle", str(vehicle)])

    def kill_companion(self, vehicle: int) -> None:
        """SIGKILL, as a crash: no offboard stop, so the vehicle's PX4 must fail over."""
        child = self.children.pop(f"companion_{vehicle}")
        os.killpg(child.pid, signal.SIGKILL)
        child.wait()

    def stop_all(self) -> dict[str, int | None]:
        """SIGTERM every child's group (companions first), wait, then SIGKILL what is left."""
        order = sorted(self.children, key=lambda n: n == "emulator")
        codes: dict[str, int | None] = {}
        for group in ([n for n in order if n != "emulator"], [n for n in order if n == "emulator"]):
            for name in group:
                _signal(self.children[name], signal.SIGTERM)
            deadline = time.time() + STOP_GRACE_S
            for name in group:
                child = self.children[name]
                try:
                    codes[name] = child.wait(max(0.1, deadline - time.time()))
                except subprocess.TimeoutExpired:
                    _signal(child, signal.SIGKILL)
                    codes[name] = child.wait()
                    codes[name] = None
        self.children.clear()
        return codes

    # ---- bus -------------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh thread: decode (microseconds) and append; never blocks."""
        try:
            payload = decode(sample.payload.to_bytes())
        except BadPayload:
            self.bad_payloads += 1
            return
        with self._lock:
            if isinstance(payload, VehicleState):
                if self.plausible.check(payload) is not None:
                    return
                self.states.append(payload)
                self.latest[payload.id] = payload
            elif isinstance(payload, DecisionMsg):
                self.decisions.append(payload)

    def _all_ready(self) -> bool:
        with self._lock:
            return all(self.latest.get(i) is not None and self.latest[i].status == "ready"
                       for i in self.ids)

    # ---- the flight ------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        from companion.monitor.record import Recorder

        from .obstacles import ObstaclePublisher

        if not self.opt.insecure:
            self.make_credentials()
        self.write_files()
        scheme = "tcp" if self.opt.insecure else "tls"
        settings = self.role_settings("router", listen=[f"{scheme}/127.0.0.1:{self.router_port}"])
        # The router only routes; mission control, the tracker and the recorder (a monitor)
        # each speak with their own credentials, as separate processes would.
        session = self.session = zenoh.open(zenoh_config(settings, "router", self.keys.fleet,
                                                         self.ids))
        roles = {role: self.open_role(role) for role in ("mission", "tracker", "monitor")}
        self.mission_session = roles["mission"]
        subscriber = roles["monitor"].declare_subscriber(self.keys.vehicles,
                                                         self._on_sample)
        recorder = Recorder(self.out_dir / "flight.mcap", self.keys.fleet, self.flight_metadata(),
                            plausibility=Plausibility(self.scenario.limits.v_max,
                                                      self.scenario.limits.accel_max)
                            ).attach(roles["monitor"])
        delay = self.scenario.scenario.comm_delay_s if self.opt.obstacle_delay_s is None \
            else self.opt.obstacle_delay_s
        obstacles = ObstaclePublisher(roles["tracker"], self.keys, self.scenario,
                                      self.opt.obstacle_rate_hz, delay)
        summary: dict[str, Any] = {}
        try:
            self.start_emulator()
            time.sleep(0.5)
            for vid in self.ids:
                self.start_companion(vid)
            obstacles.start()
            self._wait_ready()
            self.t0_s = time.time() + 1.0
            obstacles.t0_s = self.t0_s
            self._fly(roles["mission"])
        finally:
            codes = self.stop_all()
            obstacles.stop()
            subscriber.undeclare()
            recorder.close()
            for role_session in roles.values():
                role_session.close()
            session.close()
        if self.t0_s is not None:
            summary = self.write_outputs(codes)
        return summary

    def _wait_ready(self) -> None:
        deadline = time.time() + READY_TIMEOUT_S
        while not self._all_ready():
            dead = [n for n, c in self.children.items() if c.poll() is not None]
            if dead:
                raise RuntimeError(f"{dead} exited before the go; see {self.log_dir}")
            if time.time() > deadline:
                with self._lock:
                    status = {i: s.status for i, s in self.latest.items()}
                raise RuntimeError(f"not every vehicle ready within {READY_TIMEOUT_S} s: {status}")
            time.sleep(0.2)

    def _fly(self, mission: zenoh.Session) -> None:
        schedule = sorted(self.opt.schedule, key=lambda item: item[0])
        end_s = self.t0_s + self.duration_s
        next_go_s = next_show_s = 0.0
        while (now := time.time()) < end_s:
            if now >= next_go_s:
                mission.put(self.keys.mission, encode(MissionGo(SCHEMA_VERSION, self.t0_s)))
                next_go_s = now + 1.0
            while schedule and now - self.t0_s >= schedule[0][0]:
                schedule.pop(0)[1](self)
            if self.opt.show and now >= next_show_s:
                self._show(now)
                next_show_s = now + 1.0
            time.sleep(0.05)

    def _show(self, now: float) -> None:
        with self._lock:
            latest = dict(self.latest)
        cells = []
        for vid, target in zip(self.ids, (v.target for v in self.scenario.vehicles)):
            s = latest.get(vid)
            if s is None:
                cells.append(f"{vid}:-")
                continue
            dist = float(np.linalg.norm(np.subtract(s.position_ned_m, target)))
            cells.append(f"{vid}:{s.status[:6]} n={s.position_ned_m[0]:6.1f} "
                         f"e={s.position_ned_m[1]:5.1f} to_go={dist:5.1f}")
        print(f"t={now - self.t0_s:5.1f}s  " + " | ".join(cells), flush=True)

    # ---- outputs -----------------------------------------------------------------------------
    def track(self) -> Track:
        """The recorded states resampled (linear) onto the grid t = 0, 0.05, ... from t0."""
        s = self.scenario
        t = time_grid(self.duration_s)
        return track_from_states(t, self.t0_s, self.states, scenario_obstacles(s, t), self.ids,
                                 [v.target for v in s.vehicles])

    def flight_metadata(self) -> dict[str, str]:
        """What ``fleet-sim report`` needs beyond the bus to judge the recording as this run."""
        s = self.scenario
        return {"scenario": s.name, "d_safe_m": repr(s.limits.d_safe_m),
                "arrival_radius_m": repr(s.scenario.arrival_radius_m),
                "duration_s": repr(self.duration_s)}

    def live_stats(self, exit_codes: dict[str, int | None]) -> dict[str, Any]:
        flying = [d for d in self.decisions if d.t_s >= self.t0_s]
        latency_ms = np.array([d.latency_s for d in flying]) * 1e3
        compute_ms = np.array([d.compute_s for d in flying]) * 1e3
        expected = len(self.ids) * self.duration_s / self.scenario.scenario.dt_s

        def pct(x: np.ndarray, q: float) -> float | None:
            return round(float(np.percentile(x, q)), 3) if x.size else None

        return {
            "decisions": len(flying),
            "decisions_expected": int(expected),
            "latency_ms": {"median": pct(latency_ms, 50), "p99": pct(latency_ms, 99)},
            "compute_ms": {"median": pct(compute_ms, 50), "p99": pct(compute_ms, 99)},
            "basis": {b: sum(d.basis == b for d in flying) for b in ("formation", "individual", "none")},
            "infeasible": sum(not d.feasible for d in flying),
            "bad_payloads": self.bad_payloads,
            "exit_codes": exit_codes,
        }

    def write_outputs(self, exit_codes: dict[str, int | None]) -> dict[str, Any]:
        s = self.scenario
        flying = [d for d in self.decisions if d.t_s >= self.t0_s]
        timing = Timing(len(flying), float(sum(d.compute_s for d in flying)),
                        max(time.time() - self.t0_s, 0.0))
        summary = write_outputs(self.track(), self.out_dir, s.name, s.limits.d_safe_m,
                                s.scenario.arrival_radius_m, timing)
        live = self.live_stats(exit_codes)
        (self.out_dir / "live.json").write_text(json.dumps(live, indent=2) + "\n")
        return {**summary, "live": live}


def _signal(child: subprocess.Popen[bytes], sig: int) -> None:
    try:
        os.killpg(child.pid, sig)
    except ProcessLookupError:
        pass


def run_live(scenario: Scenario, out_dir: Path, options: RunOptions = RunOptions()) -> dict[str, Any]:
    """Fly ``scenario`` live; returns the summary (plus ``live`` stats)."""
    return LiveRun(scenario, out_dir, options).run()
