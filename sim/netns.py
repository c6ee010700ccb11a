"""Separate hosts on one Linux machine: a network namespace per host, each with one veth pair
to a bridge in a namespace of its own, and packet loss made inside the host namespaces only.

Layout for hosts ``h_0 .. h_(n-1)`` and a tag ``T`` (unique per run; every name carries
``hosts`` so that what a run made is easy to tell apart and to clean up):

- namespace ``hosts-T-<host>`` per host: ``lo`` up and veth ``hostsTa<k>`` with address
  ``10.42.0.(k + 1)/24``;
- namespace ``hosts-T-bridge``: bridge ``hostsbr`` with the peers ``hostsTb<k>``.

Loss (:meth:`HostNet.set_loss`): one iptables rule per host, on its veth's INPUT,
``-m statistic --mode random --probability P -j DROP``: a packet from one host to another
passes exactly one such rule, so each direction of each link loses P of its packets. ``tc
netem`` is not used: the kernels here have no netem module. Delay is a user-space proxy on
the router links (:mod:`sim.delayproxy`). Nothing outside these namespaces is touched;
:meth:`HostNet.down` deletes them all (the veths and the bridge go with them). Needs root and
iproute2/iptables; :class:`NetnsError` says so when a namespace cannot be made.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass

__all__ = ["NetnsError", "Host", "HostNet", "SUBNET", "MAX_HOSTS"]

SUBNET = "10.42.0"
#: 10.42.0.1 .. 10.42.0.64: more hosts than this would be more namespaces than a test wants.
MAX_HOSTS = 64
BRIDGE = "hostsbr"


class NetnsError(RuntimeError):
    """A namespace, link or rule could not be made: the message says what to fix."""


@dataclass(frozen=True)
class Host:
    name: str
    netns: str
    veth: str
    address: str

    def exec_argv(self, argv: list[str]) -> list[str]:
        """``argv`` run inside this host's namespace (``ip netns exec`` execs, so the pid,
        signals and PR_SET_PDEATHSIG reach the command itself)."""
        return ["ip", "netns", "exec", self.netns, *argv]


def _run(argv: list[str]) -> None:
    try:
        done = subprocess.run(argv, capture_output=True, text=True)
    except FileNotFoundError as exc:
        raise NetnsError(f"separate hosts need iproute2 and iptables: {exc}") from None
    if done.returncode != 0:
        raise NetnsError(f"`{' '.join(argv)}` failed: {done.stderr.strip() or done.returncode} "
                         "(separate hosts need root, iproute2 and iptables)")


class HostNet:
    """The namespaces of one run; a context manager: up on enter, always down on exit."""

    def __init__(self, names: list[str], tag: str | None = None) -> None:
        if not 1 <= len(names) <= MAX_HOSTS or len(set(names)) != len(names):
            raise ValueError(f"separate hosts: 1..{MAX_HOSTS} distinct host names, got {names}")
        self.tag = tag or f"{os.getpid() % 100000}"
        if not self.tag.isalnum() or len(self.tag) > 5:
            raise ValueError(f"separate hosts: the tag must be 1-5 letters or digits, got {self.tag!r}")
        self.bridge_netns = f"hosts-{self.tag}-bridge"
        self.hosts = {name: Host(name, f"hosts-{self.tag}-{name}", f"hosts{self.tag}a{k}",
                                 f"{SUBNET}.{k + 1}") for k, name in enumerate(names)}
        self._made: list[str] = []
        self.loss = 0.0

    def __getitem__(self, name: str) -> Host:
        return self.hosts[name]

    def __enter__(self) -> HostNet:
        self.up()
        return self

    def __exit__(self, *exc: object) -> None:
        self.down()

    def up(self) -> None:
        """Make every namespace, the bridge and the links; on any failure undo what was made."""
        try:
            self._netns(self.bridge_netns)
            _run(["ip", "-n", self.bridge_netns, "link", "add", BRIDGE, "type", "bridge"])
            _run(["ip", "-n", self.bridge_netns, "link", "set", BRIDGE, "up"])
            for k, host in enumerate(self.hosts.values()):
                self._netns(host.netns)
                peer = f"hosts{self.tag}b{k}"
                _run(["ip", "-n", host.netns, "link", "add", host.veth, "type", "veth",
                      "peer", "name", peer, "netns", self.bridge_netns])
                _run(["ip", "-n", self.bridge_netns, "link", "set", peer, "master", BRIDGE, "up"])
                _run(["ip", "-n", host.netns, "addr", "add", f"{host.address}/24", "dev", host.veth])
                _run(["ip", "-n", host.netns, "link", "set", host.veth, "up"])
        except BaseException:
            self.down()
            raise

    def _netns(self, name: str) -> None:
        _run(["ip", "netns", "add", name])
        self._made.append(name)
        _run(["ip", "-n", name, "link", "set", "lo", "up"])

    def set_loss(self, probability: float) -> None:
        """Drop ``probability`` of the packets arriving at each host from the others (0: none)."""
        if not 0.0 <= probability < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {probability}")
        for host in self.hosts.values():
            if self.loss > 0.0:
                _run(host.exec_argv(["iptables", "-D", *self._rule(host, self.loss)]))
            if probability > 0.0:
                _run(host.exec_argv(["iptables", "-A", *self._rule(host, probability)]))
        self.loss = probability

    def dropped(self) -> dict[str, int]:
        """Packets the loss rules dropped so far, per host (the kernel's counters)."""
        counts = {}
        for name, host in self.hosts.items():
            done = subprocess.run(host.exec_argv(["iptables", "-L", "INPUT", "-v", "-x", "-n"]),
                                  capture_output=True, text=True)
            counts[name] = sum(int(line.split()[0]) for line in done.stdout.splitlines()
                               if "statistic" in line and line.split()[0].isdigit())
        return counts

    @staticmethod
    def _rule(host: Host, probability: float) -> list[str]:
        return ["INPUT", "-i", host.veth, "-m", "statistic", "--mode", "random",
                "--probability", f"{probability:.6f}", "-j", "DROP"]

    def down(self) -> None:
        """Delete every namespace this run made (their veths, bridge and rules go with them)."""
        while self._made:
            subprocess.run(["ip", "netns", "del", self._made.pop()], capture_output=True)
