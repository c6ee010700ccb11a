"""Separate hosts (issue 10, item 6; README "Airspace", "Separate hosts"): every vehicle's
emulated PX4, Zenoh router and companion in a network namespace of its own, mission control on
a ground host, the routers a full mesh over veths to a bridge namespace (``sim/hosts.py``).

The ``crossing`` scenario (two pairs crossing at right angles, ~25 s of flight) is flown with
the links between hosts impaired: 50 ms one-way delay, 5 % loss, 100 ms with 5 %, each must
end with 0 collisions and every vehicle arrived, and the impairment must be shown to have been
there (the states' age at the ground, the loss rules' kernel counters). 150 ms with 10 % is the
degraded case (``slow``): never no avoidance. And one host's router dies mid-flight and comes
back: the others fly on, the cut-off vehicle says so and rejoins.

Needs root (CI runs as root): where the namespaces cannot be made, each test fails saying why.
Each flight ~45-50 s of wall time on 2 cores (--durations, one run).
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from itertools import count
from pathlib import Path

import numpy as np
import pytest

from companion.monitor.record import read_recording
from companion.scenario import load_scenario
from companion.schema import VehicleState
from sim.hosts import HostsOptions, HostsRun
from sim.netns import HostNet, NetnsError
from sim.runner import LiveRun, RunOptions

pytestmark = pytest.mark.timeout(300)
_serial = count()


def _tag() -> str:
    return f"{os.getpid() % 1000}{next(_serial)}"


def _netns_left(tag: str) -> list[str]:
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return [line.split()[0] for line in listed.splitlines() if line.startswith(f"hosts-{tag}-")]


def _fly(tmp_path: Path, hosts: HostsOptions, options: RunOptions = RunOptions()
         ) -> tuple[dict, Path]:
    out = tmp_path / "flight"
    run = HostsRun(load_scenario("crossing"), out, options, hosts)
    try:
        summary = run.run()
    except NetnsError as exc:
        pytest.fail(f"separate hosts need network namespaces (root, iproute2, iptables): {exc}")
    finally:
        left = _netns_left(run.net.tag)
        for name in left:  # never leave one behind, even when the run's own cleanup failed
            subprocess.run(["ip", "netns", "del", name], check=False)
    assert not left, f"the run left namespaces behind: {left}"
    return summary, out


def _brief(summary: dict, out: Path) -> str:
    """The numbers README quotes (printed; ``pytest -s`` shows them)."""
    live, ages = summary["live"], np.percentile(_ages_at_ground_ms(out), [5, 50, 95])
    return json.dumps({k: summary[k] for k in ("collisions", "min_separation_m", "all_arrived")}
                      | {k: live[k] for k in ("basis", "agreement", "decisions", "latency_ms")}
                      | {"dropped": live["hosts"]["packets_dropped"],
                         "age_at_ground_ms_p5_p50_p95": ages.round(1).tolist(),
                         "gaps_s": {v: s["gaps_s"] for v, s in summary["vehicles"].items()}})


def _log_events(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.startswith("{")]


def _ages_at_ground_ms(out: Path) -> np.ndarray:
    """How old each vehicle state was when mission control (the ground host) recorded it."""
    rec = read_recording(out / "flight.mcap")
    return np.array([m.recv_s - m.record.t_meas_s for m in rec.messages
                     if isinstance(m.record, VehicleState)]) * 1e3


def _assert_flown_safe(summary: dict) -> None:
    assert summary["collisions"] == 0 and summary["all_arrived"], json.dumps(
        {k: summary[k] for k in ("collisions", "min_separation_m", "all_arrived", "faults")})
    live = summary["live"]
    assert live["basis"]["none"] == 0, live["basis"]  # never no avoidance
    assert all(code == 0 for code in live["exit_codes"].values()), live["exit_codes"]


def test_hosts_are_namespaces_on_a_bridge_and_lose_what_the_rule_drops() -> None:
    sent, loss = 2000, 0.1
    try:
        net = HostNet(["ground", "v0"], _tag())
        net.up()
    except NetnsError as exc:
        pytest.fail(f"separate hosts need network namespaces (root, iproute2, iptables): {exc}")
    try:
        assert sorted(_netns_left(net.tag)) == sorted(
            [net.bridge_netns, net["ground"].netns, net["v0"].netns])
        net.set_loss(loss)
        receiver = subprocess.Popen(net["ground"].exec_argv([
            "python3", "-c", "import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM);"
            "s.bind(('0.0.0.0', 9999)); s.settimeout(2.0); n = 0\n"
            "try:\n    while True: s.recv(64); n += 1\nexcept OSError: print(n)"]),
            stdout=subprocess.PIPE, text=True)
        time.sleep(1.0)
        subprocess.run(net["v0"].exec_argv([
            "python3", "-c", "import socket, time; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
            f"for i in range({sent}):\n    s.sendto(b'x' * 32, ('{net['ground'].address}', 9999));"
            " time.sleep(0.0005)"]), check=True, timeout=60)
        received = int(receiver.communicate(timeout=30)[0])
        dropped = net.dropped()
    finally:
        net.down()
    assert _netns_left(net.tag) == []
    # Every packet that did not arrive was dropped by the ground's rule, none by v0's (it
    # received nothing); the fraction is the rule's probability (binomial sd 0.7 %).
    assert received + dropped["ground"] == sent and dropped["v0"] == 0, (received, dropped)
    assert 0.07 <= dropped["ground"] / sent <= 0.13, dropped


#: The delay and the loss each alone are soak runs (``-m slow``, ``make test-all``): the default
#: run flies their combination, which has both impairments (and 44 s a flight is what the
#: 20-minute ``make test`` cannot spend three times).
@pytest.mark.parametrize("delay_ms, loss", [
    pytest.param(50.0, 0.0, id="50ms", marks=pytest.mark.slow),
    pytest.param(0.0, 0.05, id="5pct", marks=pytest.mark.slow),
    pytest.param(100.0, 0.05, id="100ms-5pct")])
def test_a_crossing_on_separate_hosts_through_impaired_links_has_no_collision(
        tmp_path: Path, delay_ms: float, loss: float) -> None:
    summary, out = _fly(tmp_path, HostsOptions(delay_ms, loss, _tag()))
    print(_brief(summary, out))
    _assert_flown_safe(summary)
    hosts = summary["live"]["hosts"]
    assert hosts["names"] == ["ground", "v0", "v1", "v2", "v3"]
    # The impairment was there: each state crossed one delayed link to the ground, and the
    # loss rules dropped packets (none without loss).
    ages_ms = _ages_at_ground_ms(out)
    assert ages_ms.size > 1000 and np.percentile(ages_ms, 5) >= delay_ms, np.percentile(ages_ms, 5)
    dropped = sum(hosts["packets_dropped"].values())
    assert dropped > 0 if loss else dropped == 0, hosts["packets_dropped"]
    # Each companion is a client of its own host's router only (no direct links across hosts).
    for vid in range(4):
        joined = [e for e in _log_events(out / "logs" / f"companion_{vid}.log")
                  if e["event"] == "bus_joined"]
        assert joined and all(e["routers"] == 1 and e["peers"] == 0 for e in joined), joined


@pytest.mark.slow
def test_at_150ms_and_10pct_loss_the_fleet_degrades_to_individual_avoidance(tmp_path: Path) -> None:
    summary, out = _fly(tmp_path, HostsOptions(150.0, 0.10, _tag()))
    live = summary["live"]
    print(_brief(summary, out))
    _assert_flown_safe(summary)
    assert live["basis"]["individual"] > 0, live["basis"]


CUT_OFF = 1
KILL_AT_S, RESTART_AT_S = 4.0, 8.0


def test_one_hosts_router_dies_and_comes_back_while_the_others_fly_on(tmp_path: Path) -> None:
    done: dict[str, float] = {}

    def at(what: str, action):  # noqa: ANN001, ANN202
        def run(r: LiveRun) -> None:
            # When it began: start_router returns once the router answers, which its clients
            # may notice first (restored 0.13 s before it returned, at load 17).
            started_s = time.time()
            action(r)
            done[what] = started_s
        return run

    schedule = [(KILL_AT_S, at("kill", lambda r: r.kill_router(f"v{CUT_OFF}"))),
                (RESTART_AT_S, at("restart", lambda r: r.start_router(f"v{CUT_OFF}")))]
    summary, out = _fly(tmp_path, HostsOptions(tag=_tag()), RunOptions(schedule=schedule))
    print(_brief(summary, out))
    assert list(done) == ["kill", "restart"], done
    assert summary["collisions"] == 0 and summary["all_arrived"], json.dumps(summary, indent=1)
    codes = summary["live"]["exit_codes"]
    assert all(code == 0 for name, code in codes.items()), codes
    assert summary["live"]["basis"]["none"] == 0

    # The cut-off companion lost its bus at the kill and got it back after the restart.
    events = _log_events(out / "logs" / f"companion_{CUT_OFF}.log")
    lost = [e for e in events if e["event"] == "bus_lost"]
    restored = [e for e in events if e["event"] == "bus_restored"]
    assert len(lost) == 1 and len(restored) == 1, (lost, restored)
    assert done["kill"] - 0.5 <= lost[0]["t"] <= done["kill"] + 2.0
    assert done["restart"] <= restored[0]["t"] <= done["restart"] + 10.0
    # Meanwhile it flew individual avoidance (its pair mate missing) until the mate's last state
    # was older than staleness_s, then on alone, avoiding the others as silent; never none.
    basis = [(e["t"], e["basis"], e["missing"]) for e in events if e["event"] == "decision_basis"]
    assert any(b == "individual" and m == [0] and lost[0]["t"] <= t <= restored[0]["t"]
               for t, b, m in basis), basis
    # Nobody else lost the bus; the others saw it missing and flew on.
    for vid in (0, 2, 3):
        assert not any(e["event"] == "bus_lost"
                       for e in _log_events(out / "logs" / f"companion_{vid}.log")), vid
    mate = [e for e in _log_events(out / "logs" / "companion_0.log")
            if e["event"] == "decision_basis" and e["t"] >= done["kill"]]
    assert any(CUT_OFF in e["missing"] for e in mate), mate
    # The ground did not hear it while it was cut off (a gap), and heard it again.
    gaps = summary["vehicles"][str(CUT_OFF)]["gaps_s"]
    assert gaps and all(KILL_AT_S - 0.5 <= a and b <= RESTART_AT_S + 10.0 for a, b in gaps), gaps
    assert not any(summary["vehicles"][str(v)]["gaps_s"] for v in (0, 2, 3)), summary["vehicles"]
