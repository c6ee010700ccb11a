"""The chaos flight (issue 9): one live flight through, in sequence, a frozen companion, a
killed and restarted companion, a killed and restarted router, 5 % packet loss on the bus and
garbage on the bus. It must end with 0 collisions, every vehicle arrived, every companion
exiting 0, and a recording that is complete except for gaps the summary names.

It runs in a network namespace of its own (``faults-chaos-PID``: its loopback is the bus and
the only thing impaired), so it needs root (CI runs as root); without one it fails and says
why. ~75 s of wall time (short_keeping, 25 s + 12 s extra of flight, setup and teardown).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.monitor.record import read_recording
from companion.schema import VehicleState
from sim.report import report

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
pytestmark = pytest.mark.timeout(420)
#: After a restart a companion needs MAVSDK's connect, health and offboard before it publishes.
REJOIN_S = 10.0
#: How long before a fault a vehicle's last state may have been sent (below).
STATE_LEAD_S = 0.5


def _netns(tmp_path: Path) -> str:
    name = f"faults-chaos-{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if made.returncode != 0:
        pytest.fail(f"the chaos test needs a network namespace (root, iproute2): `ip netns add "
                    f"{name}` said {made.stderr.strip()!r}")
    subprocess.run(["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"], check=True)
    return name


def test_a_flight_through_every_fault_in_sequence_ends_safe_and_says_what_it_missed(tmp_path):
    ns = _netns(tmp_path)
    out = tmp_path / "chaos"
    try:
        proc = subprocess.run(["ip", "netns", "exec", ns, sys.executable,
                               str(HERE / "chaos_flight.py"), str(out)],
                              capture_output=True, text=True, timeout=400, cwd=ROOT)
    finally:
        subprocess.run(["ip", "netns", "del", ns], check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    chaos = json.loads((out / "chaos.json").read_text())
    summary, when = chaos["summary"], dict(chaos["done"])
    assert list(when) == ["freeze", "thaw", "kill", "restart", "router_kill", "router_start",
                          "loss_on", "garbage", "loss_off"], chaos["done"]

    assert summary["collisions"] == 0 and summary["all_arrived"], json.dumps(summary, indent=1)
    codes = summary["live"]["exit_codes"]
    assert all(codes[f"companion_{i}"] == 0 for i in range(5)), codes
    assert codes["mission"] == 0 and codes["router"] == 0 and codes["emulator"] == 0, codes

    # The bus outage is named, and each vehicle's gaps lie inside a fault's window. A gap starts
    # at the last state heard, which may come up to STATE_LEAD_S before the fault (a starved
    # process publishes late: one run at load 11 failed the earlier 0.1 s).
    outages = [f for f in summary["faults"] if f.startswith("bus lost at")]
    assert len(outages) == 1, summary["faults"]
    windows = {0: [], 1: [(when["freeze"], when["thaw"] + 1.0)],
               4: [(when["kill"], when["restart"] + REJOIN_S)]}
    router_window = (when["router_kill"], when["router_start"] + 2.0)
    for vid, v in summary["vehicles"].items():
        allowed = windows.get(int(vid), []) + [router_window]
        for start, end in v["gaps_s"]:
            assert any(a - STATE_LEAD_S <= start and end <= b for a, b in allowed), \
                (vid, v["gaps_s"], allowed)
    assert summary["vehicles"]["4"]["gaps_s"], "the killed companion left no gap?"

    # The recording is complete (footer) and marks the router outage; its report names it.
    rec = read_recording(out / "flight.mcap")
    assert rec.complete
    rep = report(out / "flight.mcap", tmp_path / "report")
    assert any("recorder lost the bus" in f for f in rep["faults"]), rep["faults"]
    assert rep["collisions"] == 0

    # The frozen companion never published an old position as fresh: its track has no jumps.
    states = sorted((m.record for m in rec.messages if isinstance(m.record, VehicleState)
                     and m.record.id == 1), key=lambda s: s.t_meas_s)
    for a, b in zip(states, states[1:]):
        dt = b.t_meas_s - a.t_meas_s
        if 0 < dt < 0.5:
            jump = float(np.linalg.norm(np.subtract(b.position_ned_m, a.position_ned_m)))
            assert jump <= 10.0 * dt + 0.5, (a, b)

    logs = {i: (out / "logs" / f"companion_{i}.log").read_text() for i in range(5)}
    # The frozen companion says it stalled. Whether it also finds its telemetry old depends on
    # which comes first after SIGCONT, its tick or MAVSDK's queued update (mavsdk_server, its
    # child, was not frozen): a race, not a behaviour to assert.
    assert '"stalled"' in logs[1]
    assert all('"bus_lost"' in text and '"bus_restored"' in text for text in logs.values())
    assert all("bad_payload_ignored" in text for i, text in logs.items() if i != 2)
