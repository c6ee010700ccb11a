"""Progress of a large offline run off a terminal: a line at least every heartbeat, even while
one step takes longer than that (a 20,000-vehicle run printed "step 0/500 (0 %)" and then
nothing for 90 s), each with an ETA once a step is done."""

from __future__ import annotations

import io
import re
import time

import msgspec

from companion.scenario import load_scenario
from sim.progress import LARGE_VEHICLE_STEPS, ProgressLines, progress_bar


def _large():
    s = load_scenario("short_keeping")
    info = msgspec.structs.replace(s.scenario, duration_s=3600.0)
    assert len(s.vehicles) * 3600.0 / info.dt_s > LARGE_VEHICLE_STEPS
    return msgspec.structs.replace(s, scenario=info)


def test_a_step_longer_than_the_heartbeat_still_prints_lines(capsys):
    with progress_bar(_large(), every_s=0.2) as progress:
        assert progress is not None
        progress(0, 72_000)
        time.sleep(1.0)  # one long first step: five heartbeats
    err = capsys.readouterr().err.splitlines()
    beats = [line for line in err if "step 0/72000 (0 %)" in line]
    assert len(beats) >= 3, err
    assert all("ETA after the first step" in line for line in beats), beats


def test_lines_carry_elapsed_time_and_an_eta_from_the_steps_done():
    now = [0.0]
    out = io.StringIO()
    lines = ProgressLines(out, every_s=10.0, clock=lambda: now[0])
    try:
        lines(0, 500)
        now[0] = 40.0
        lines(10, 500)  # 10 steps in 40 s: 490 more take 1960 s
        assert lines.line() == "fleet-sim offline: step 10/500 (2 %), 40 s, ETA 32.7 min"
        deadline = time.monotonic() + 5.0
        while out.getvalue().count("\n") < 2 and time.monotonic() < deadline:
            time.sleep(0.05)  # the heartbeat: 40 s since the last line on this clock
        now[0] = 45.0
        lines(50, 500)  # 10 %: a line of its own
    finally:
        lines.close()
    text = out.getvalue().splitlines()
    assert text[0] == "fleet-sim offline: step 0/500 (0 %), 0 s, ETA after the first step"
    assert text[1] == "fleet-sim offline: step 10/500 (2 %), 40 s, ETA 32.7 min"
    assert re.fullmatch(r"fleet-sim offline: step 50/500 \(10 %\), 45 s, ETA 6\.8 min", text[2]), text
