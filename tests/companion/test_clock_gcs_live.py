"""Live, on the emulator through MAVSDK (issue 22's clock target and GCS visibility): a vehicle
whose GPS time is 200 ms off the host's clock is refused with the reason; one 30 ms off flies
with the offset in its states; a threat it avoids reaches a pymavlink ground station on the
emulator's GCS port as STATUSTEXT and COLLISION."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from companion.config import load_config
from companion.daemon import Daemon
from companion.schema import SCHEMA_VERSION, ObstacleTrack
from sim.testkit import EmulatedFleet

pytestmark = pytest.mark.timeout(120)

FLEET = """
[fleet]
name = "clk"
[zenoh]
insecure = true
[mission]
takeoff_alt_m = 3.0
setup_timeout_s = 30.0
[[vehicles]]
id = 0
start = [0.0, 0.0, -3.0]
target = [0.0, 0.0, -3.0]
mavlink_url = "{url}"
"""


def daemon_for(tmp_path: Path, url: str) -> Daemon:
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET.format(url=url))
    return Daemon(load_config(path, 0))


async def run_until(d: Daemon, done, timeout_s: float) -> int | None:
    """Run the daemon until ``done()`` (then stop it) or until it returns by itself."""
    stop = asyncio.Event()
    task = asyncio.create_task(d.run(stop))
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not task.done() and not done() and asyncio.get_running_loop().time() < deadline:
        await asyncio.sleep(0.1)
    stop.set()
    return await asyncio.wait_for(task, 15.0)


def test_a_200_ms_clock_is_refused_and_a_30_ms_one_flies_told_to_the_gcs(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)

    async def main() -> None:
        with EmulatedFleet(count=1) as fleet:
            v = fleet[0]
            gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{v.gcs_port}", source_system=255,
                                             dialect="common")
            try:
                v.clock_skew(0.2)  # the vehicle's GPS time 200 ms ahead: the host is -200 ms off
                d = daemon_for(tmp_path, v.mavsdk_url)
                assert await run_until(d, lambda: False, 40.0) == 1
                refused = [r.fields["why"] for r in caplog.records if r.getMessage() == "setup_failed"]
                assert refused and refused[0].startswith("offboard refused: this host's clock is "
                                                         "-200 ms off"), refused
                assert d.link is not None and not d.link.armed  # refused before take-off

                v.clock_skew(0.03)
                d = daemon_for(tmp_path, v.mavsdk_url)
                told: dict[str, object] = {}
                threat: list[np.ndarray] = []

                def done() -> bool:
                    if d.streaming and d.link.own is not None and d.frame is not None:
                        now = d._now()
                        own = d.link.own.position_ned_m + d.frame.offset_ned_m
                        if not threat:
                            threat.extend([own + np.array([40.0, 0.3, 0.0]), np.array([now])])
                        centre = threat[0] + np.array([-10.0, 0.0, 0.0]) * (now - threat[1][0])
                        d.view.add_obstacle(ObstacleTrack(
                            SCHEMA_VERSION, "intruder", now, tuple(centre), (-10.0, 0.0, 0.0),
                            2.0, "test"), now)
                    while (m := gcs.recv_match(blocking=False)) is not None:
                        if m.get_type() in ("STATUSTEXT", "COLLISION") and m.get_srcComponent() != 1:
                            told.setdefault(m.get_type(), m)  # the companion's, not PX4's own
                    return len(told) == 2

                assert await run_until(d, done, 45.0) == 0
                state = d.view.vehicles[("clk", 0)].items[-1]
                assert state.clock_known and state.time_base == "host"
                # The estimate's error is the link's asymmetry (loopback: a few ms).
                assert state.clock_offset_s == pytest.approx(-0.03, abs=0.01), state
                assert set(told) == {"STATUSTEXT", "COLLISION"}, told
                assert "Avoiding test intruder" in told["STATUSTEXT"].text
                assert told["COLLISION"].threat_level in (1, 2)
                assert 0.0 < told["COLLISION"].time_to_minimum_delta <= 10.0
            finally:
                gcs.close()

    asyncio.run(main())
