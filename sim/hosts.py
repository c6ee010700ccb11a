"""``fleet-sim hosts``: the live flight with every vehicle on a host of its own.

The deployment of README's "On a real airframe" (and of rmw_zenoh: a Zenoh router per host,
explicit endpoints, multicast scouting off), on one Linux machine: each host is a network
namespace (:mod:`sim.netns`) with its own loopback and one veth to a shared bridge.

- host ``v<i>`` (one per vehicle): its emulated PX4 (``fleet-sim vehicles --vehicle i``, the
  SITL ports 14580+i / 14540+i on the host's own loopback), its router (``fleet-sim router``
  on ``tcp/0.0.0.0:7447``) and its companion, a Zenoh *client* of ``tcp/127.0.0.1:7447``;
- host ``ground``: its router and mission control (a client too: obstacle tracks, the go, the
  recording ``flight.mcap`` and ``summary.json``).

Topology: a full mesh, every router linked to every other (each connects to the hosts before
it: ``ground`` first, then ``v0``, ...). Why a mesh and not a star through the ground: a
sample crosses exactly one router link (vehicle to vehicle is one hop, so the link delay is the
vehicle-to-vehicle delay), and the loss of any one host's router cuts off only that host. A
client's samples go through its router and routers forward to each other; peers would link
to each other directly across hosts and need each other's addresses.

Impairment, on the links between hosts only (a vehicle's MAVLink and its own router link stay
local): delay by a :mod:`sim.delayproxy` per host on its outgoing router links (a fixed
one-way delay each way), loss by iptables ``statistic`` rules in each host namespace.

This process (the runner, in the machine's own namespace) hears the bus as a client of the
ground router through a Unix socket, which crosses namespaces without a network interface:
nothing outside the namespaces is touched. Everything else is :class:`sim.runner.LiveRun`:
the same children, outputs, fault schedule and cleanup; the namespaces are deleted at the end,
also when the flight fails.
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from companion.config import ZenohSettings
from companion.scenario import Scenario

from .netns import Host, HostNet, NetnsError
from .runner import LiveRun, RunOptions

__all__ = ["HostsOptions", "HostsRun", "run_hosts", "NetnsError", "GROUND", "ROUTER_PORT"]

GROUND = "ground"
ROUTER_PORT = 7447
#: Host k's proxy listens on 127.0.0.1:(PROXY_PORT_BASE + j) for its link to host j.
PROXY_PORT_BASE = 7500
#: PX4 SITL's API ports: every host has its own loopback, so the defaults never clash.
API_BIND_BASE, API_REMOTE_BASE = 14580, 14540
LOCAL_ROUTER = f"tcp/127.0.0.1:{ROUTER_PORT}"


@dataclass(frozen=True)
class HostsOptions:
    #: One-way delay on every router link between hosts, each direction, milliseconds.
    delay_ms: float = 0.0
    #: Probability that a packet between hosts is dropped, per direction.
    loss: float = 0.0
    #: Names the namespaces (``hosts-<tag>-...``); default: from this process's pid.
    tag: str | None = None


class HostsRun(LiveRun):
    """One live flight on separate hosts; use :meth:`run`, which always cleans up."""

    def __init__(self, scenario: Scenario, out_dir: Path, options: RunOptions = RunOptions(),
                 hosts: HostsOptions = HostsOptions()) -> None:
        if options.connect is not None:
            raise ValueError("separate hosts run their own routers; --connect does not apply")
        if options.vehicles_per_process != 1:
            raise ValueError("separate hosts fly one companion per vehicle host; "
                             "vehicles_per_process does not apply")
        # Explicitly insecure for now (every process logs insecure_bus): mutual TLS between
        # hosts needs each host's router certificate to name its address; not made yet.
        super().__init__(scenario, out_dir, replace(options, insecure=True))
        self.hosts_opt = hosts
        self.names = [GROUND, *(f"v{i}" for i in self.ids)]
        self.net = HostNet(self.names, hosts.tag)
        self.router_endpoint = LOCAL_ROUTER  # every host's own router, on its own loopback
        self.tap = Path(tempfile.gettempdir()) / f"hosts-{self.net.tag}-ground.sock"

    # ---- where the parts are ---------------------------------------------------------------
    def host(self, name: str) -> Host:
        """The host child ``name`` runs on: ``mission`` on the ground, ``companion_3`` on v3,
        ``router_v1``/``proxy_v1``/``emulator_v1`` on v1."""
        part, _, where = name.partition("_")
        if part == "mission":
            return self.net[GROUND]
        return self.net[f"v{where}" if part == "companion" else where]

    def command(self, name: str, argv: list[str]) -> list[str]:
        return self.host(name).exec_argv(argv)

    def mavlink_url(self, vehicle: int) -> str:
        return f"udpin://127.0.0.1:{API_REMOTE_BASE + vehicle}"

    def companion_zenoh(self) -> dict[str, Any]:
        return {"mode": "client", "connect": [LOCAL_ROUTER], "insecure": True}

    def mission_bus_args(self) -> list[str]:
        return ["--connect", LOCAL_ROUTER, "--mode", "client"]

    def runner_bus(self) -> ZenohSettings:
        return ZenohSettings(mode="client", connect=[f"unixsock-stream/{self.tap}"], insecure=True)

    def links(self, name: str) -> list[Host]:
        """The hosts whose routers ``name``'s router connects to (every host before it)."""
        return [self.net[n] for n in self.names[:self.names.index(name)]]

    def _connect_to(self, name: str) -> list[str]:
        if self.hosts_opt.delay_ms <= 0.0:
            return [f"tcp/{h.address}:{ROUTER_PORT}" for h in self.links(name)]
        return [f"tcp/127.0.0.1:{PROXY_PORT_BASE + self.names.index(h.name)}"
                for h in self.links(name)]

    # ---- processes ---------------------------------------------------------------------------
    def start_router(self, name: str | None = None) -> None:
        """Every host's router (and delay proxy); with ``name``, that host's router again,
        on the same endpoint, after :meth:`kill_router`."""
        for host in [name] if name else self.names:
            if name is None and self.hosts_opt.delay_ms > 0.0 and self.links(host):
                self._start_proxy(host)
            tap = ["--listen", f"unixsock-stream/{self.tap}"] if host == GROUND else []
            self._start_router(f"router_{host}", [
                "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}", *tap,
                *(arg for ep in self._connect_to(host) for arg in ("--connect", ep))])

    def _start_proxy(self, name: str) -> None:
        forwards = [f"127.0.0.1:{PROXY_PORT_BASE + self.names.index(h.name)}="
                    f"{h.address}:{ROUTER_PORT}" for h in self.links(name)]
        self._spawn(f"proxy_{name}", [
            *self._fleet_sim(), "delay-proxy", "--delay-ms", repr(self.hosts_opt.delay_ms),
            *(arg for f in forwards for arg in ("--forward", f))])

    def kill_router(self, name: str | None = None) -> None:
        """SIGKILL host ``name``'s router, as a crash: that host is cut off from the others."""
        if name is None:
            raise ValueError("separate hosts: name the host whose router dies, e.g. 'v1'")
        self._kill(f"router_{name}")

    def start_emulator(self) -> None:
        """One emulated PX4 per vehicle host, on the SITL ports of its own loopback."""
        for vid in self.ids:
            self._spawn(f"emulator_v{vid}", [
                *self._fleet_sim(), "vehicles", "--scenario", str(self.scenario_path),
                "--vehicle", str(vid), "--no-gcs", "--api-bind-base", str(API_BIND_BASE),
                "--api-remote-base", str(API_REMOTE_BASE), "--log-level", "WARNING",
                *(f"--param={k}={v}" for k, v in self.opt.emulator_params.items())])

    @staticmethod
    def _fleet_sim() -> list[str]:
        return [sys.executable, "-m", "sim.cli"]

    # ---- the flight ------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Make the hosts, fly, and always delete them again (NetnsError if they cannot be
        made: no root, no iproute2)."""
        with self.net:
            self.net.set_loss(self.hosts_opt.loss)
            try:
                return super().run()
            finally:
                self.tap.unlink(missing_ok=True)

    def live_extra(self) -> dict[str, Any]:
        return {"hosts": {"names": self.names, "netns": [h.netns for h in self.net.hosts.values()],
                          "delay_ms": self.hosts_opt.delay_ms, "loss": self.hosts_opt.loss,
                          "packets_dropped": self.net.dropped(),
                          "topology": "full mesh: one router per host, each linked to every other"}}


def run_hosts(scenario: Scenario, out_dir: Path, options: RunOptions = RunOptions(),
              hosts: HostsOptions = HostsOptions()) -> dict[str, Any]:
    """Fly ``scenario`` live on separate hosts; returns the summary (plus ``live`` stats)."""
    return HostsRun(scenario, out_dir, options, hosts).run()
