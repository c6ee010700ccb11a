"""The chaos flight's driver, run inside a network namespace by ``test_chaos.py``:
``python tests/companion/chaos_flight.py OUT_DIR``.

One live ``short_keeping`` flight (``sim.runner.LiveRun``) with, in sequence (scenario time):
companion 1 frozen (SIGSTOP) for 3 s, companion 4 killed (SIGKILL) and restarted, the router
killed and restarted on its port, 5 % of the bus's TCP packets dropped (iptables
``statistic`` on the namespace's loopback, TCP only: MAVLink is UDP and not touched),
and garbage published on the bus. Writes ``OUT_DIR/chaos.json``: the schedule as run (wall
times) and the summary. Everything else is the runner's usual output in ``OUT_DIR``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from companion.scenario import load_scenario
from companion.schema import SCHEMA_VERSION, ObstacleTrack, encode
from sim.runner import LiveRun, RunOptions

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "config" / "scenarios" / "short_keeping.toml"
FROZEN, KILLED = 1, 4
LOSS = 0.05
#: (scenario time s, what): the faults, in sequence.
#: The crosser passes vehicle 4 (the west slot) at about t = 11 s: a vehicle whose companion
#: is dead holds (PX4 Hold) and cannot dodge, so companion 4 dies only after the crossing (a
#: run that killed it at 7 s and restarted it at 9 s collided when its rejoin took 1.6 s).
PLAN = [(2.0, "freeze"), (5.0, "thaw"), (15.0, "kill"), (17.0, "restart"), (19.0, "router_kill"),
        (21.0, "router_start"), (23.0, "loss_on"), (25.0, "garbage"), (30.0, "loss_off")]


def _iptables(action: str) -> None:
    """Every TCP packet on the loopback (the Zenoh bus: router and direct peer links; MAVLink
    is UDP and untouched) is dropped with probability LOSS."""
    subprocess.run(["iptables", action, "INPUT", "-i", "lo", "-p", "tcp", "-m", "statistic",
                    "--mode", "random", "--probability", str(LOSS), "-j", "DROP"], check=True)


def _garbage(run: LiveRun) -> None:
    nan_track = encode(ObstacleTrack(SCHEMA_VERSION, "crosser", float("nan"), (0.0, 0.0, 0.0),
                                     (0.0, 0.0, 0.0), 5.0, "chaos"))
    for key in (run.keys.state(2), run.keys.obstacle("crosser"), run.keys.mission,
                run.keys.decision(0)):
        for data in (b"\x00\xff garbage", b"", nan_track, bytes(range(256))):
            run.session.put(key, data)


def _rejoined(run: LiveRun, vid: int, timeout_s: float = 15.0) -> None:
    """Wait until the restarted companion has joined the bus again, so that the router's death
    is one it lives through (a restart that took 2.2 s on a loaded machine came up during the
    outage, saw peers only, and had no loss to report)."""
    log = run.log_dir / f"companion_{vid}.log"
    deadline = time.monotonic() + timeout_s
    while log.read_text().count('"event": "bus_joined"') < 2 and time.monotonic() < deadline:
        time.sleep(0.1)


def main(out_dir: Path) -> int:
    done: list[tuple[str, float]] = []
    actions = {
        "freeze": lambda r: r.freeze_companion(FROZEN),
        "thaw": lambda r: r.thaw_companion(FROZEN),
        "kill": lambda r: r.kill_companion(KILLED),
        "restart": lambda r: r.start_companion(KILLED),
        "router_kill": lambda r: (_rejoined(r, KILLED), r.kill_router()),
        "router_start": lambda r: r.start_router(),
        "loss_on": lambda r: _iptables("-A"),
        "garbage": _garbage,
        "loss_off": lambda r: _iptables("-D"),
    }

    def step(name: str):
        def act(run: LiveRun) -> None:
            actions[name](run)
            done.append((name, time.time() - run.t0_s))
        return act

    # COM_OBL_RC_ACT = 5: a vehicle whose companion is gone holds (PX4 Hold) until it is back.
    options = RunOptions(extra_time_s=12.0, emulator_params={"COM_OBL_RC_ACT": 5},
                         schedule=[(t, step(name)) for t, name in PLAN])
    run = LiveRun(load_scenario(SHORT), out_dir, options)
    summary = run.run()
    (out_dir / "chaos.json").write_text(json.dumps(
        {"done": done, "t0_s": run.t0_s, "summary": summary}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
