"""Issue 22's clock target on the emulator through MAVSDK: the companion daemon against a vehicle
whose GPS time is skewed by +-30 ms and +-200 ms (the ``clock_skew`` fault). Expected: +-200 ms
refused before take-off with the reason; +-30 ms flies, with the offset in its states. Then
GPS time jumping back an hour in flight: the vehicle flies on, the jump is refused and counted.

    .venv/bin/python benchmarks/clock_skew.py     (output: benchmarks/clock_skew.out.txt)
"""

from __future__ import annotations

import asyncio
import logging
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.config import load_config  # noqa: E402
from companion.daemon import Daemon  # noqa: E402
from sim.testkit import EmulatedFleet  # noqa: E402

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


class Refusals(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.why: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.getMessage() == "setup_failed":
            self.why.append(record.fields["why"])  # type: ignore[attr-defined]


async def case(url: str, folder: Path, refusals: Refusals) -> dict:
    path = folder / "fleet.toml"
    path.write_text(FLEET.format(url=url))
    d = Daemon(load_config(path, 0))
    stop = asyncio.Event()
    task = asyncio.create_task(d.run(stop))
    t0 = time.monotonic()
    while not task.done() and not (d.streaming and len(d.view.vehicles) and time.monotonic() - t0 > 12):
        await asyncio.sleep(0.1)
    stop.set()
    rc = await asyncio.wait_for(task, 15.0)
    history = d.view.vehicles.get(("clk", 0))
    s = history.items[-2] if history is not None and len(history.items) > 1 else None
    return {"exit": rc, "flew": s is not None and s.mode == "OFFBOARD",
            "offset_ms_in_state": None if s is None or not s.clock_known else round(s.clock_offset_s * 1e3, 1),
            "refused": refusals.why[-1] if rc == 1 else None}


async def jump_in_flight(v, url: str, folder: Path) -> dict:
    """GPS time jumps back an hour while the vehicle flies (bad input): it flies on, the jump
    is refused and counted, the published offset keeps its value."""
    path = folder / "fleet.toml"
    path.write_text(FLEET.format(url=url))
    d = Daemon(load_config(path, 0))
    stop = asyncio.Event()
    task = asyncio.create_task(d.run(stop))
    while not task.done() and not d.streaming:
        await asyncio.sleep(0.1)
    await asyncio.sleep(2.0)
    before = d.view.vehicles[("clk", 0)].items[-1].clock_offset_s
    v.clock_skew(-3600.0)
    await asyncio.sleep(4.0)  # 4 SYSTEM_TIMEs at 1 Hz: refused (5 would restart the estimate)
    s = d.view.vehicles[("clk", 0)].items[-1]
    result = {"streaming": d.streaming, "mode": s.mode, "clock_known": s.clock_known,
              "offset_ms_before": round(before * 1e3, 2),
              "offset_ms_after": round(s.clock_offset_s * 1e3, 2),
              "refused_counted": d.clock.jumps.count}
    stop.set()
    await asyncio.wait_for(task, 15.0)
    return result


async def main() -> None:
    refusals = Refusals()
    logging.getLogger("companion.daemon").addHandler(refusals)
    logging.getLogger("companion.daemon").setLevel(logging.INFO)
    with tempfile.TemporaryDirectory() as folder, EmulatedFleet(count=1) as fleet:
        for skew_s in (0.03, -0.03, 0.2, -0.2):
            fleet[0].clock_skew(skew_s)
            result = await case(fleet[0].mavsdk_url, Path(folder), refusals)
            print(f"GPS time {skew_s * 1e3:+.0f} ms (host {-skew_s * 1e3:+.0f} ms off): {result}",
                  flush=True)
        fleet[0].clock_skew(0.0)
        result = await jump_in_flight(fleet[0], fleet[0].mavsdk_url, Path(folder))
        print(f"GPS time jumps back 3600 s in flight: {result}", flush=True)


if __name__ == "__main__":
    asyncio.run(main())
