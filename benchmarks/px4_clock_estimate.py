"""The companion daemon's clock estimate against real PX4 SITL (same host: the true offset is
0): the offset once known, and 3 s later, with the TIMESYNC round trips it used.

    .venv/bin/python benchmarks/px4_clock_estimate.py   (output: benchmarks/px4_clock_estimate.out.txt)
"""

from __future__ import annotations

import asyncio
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from clock_skew import FLEET  # noqa: E402

from companion.config import load_config  # noqa: E402
from companion.daemon import Daemon  # noqa: E402
from sim.px4sitl import Px4Instance, find_px4_sitl, free_instances  # noqa: E402


async def main() -> None:
    instance = free_instances(1)[0]
    sitl = find_px4_sitl(os.environ.get("PX4_SITL_DIR", "/work/shared/px4-sitl"))
    with tempfile.TemporaryDirectory() as folder, Px4Instance(sitl, instance, Path(folder) / "px4") as px4:
        path = Path(folder) / "fleet.toml"
        path.write_text(FLEET.format(url=px4.mavsdk_url))
        d = Daemon(load_config(path, 0))
        stop = asyncio.Event()
        task = asyncio.create_task(d.run(stop))
        t0 = time.monotonic()
        while (d.clock is None or d.clock.clock.offset_s is None) and not task.done() \
                and time.monotonic() - t0 < 60:
            await asyncio.sleep(0.05)
        c = d.clock.clock
        print(f"PX4 SITL instance {instance}: offset once known {c.offset_s * 1e3:+.2f} ms "
              f"({len(c._samples)} SYSTEM_TIME samples)", flush=True)
        await asyncio.sleep(3.0)
        print(f"3 s later: {c.offset_s * 1e3:+.2f} ms over {len(c._samples)} samples; TIMESYNC round "
              f"trips ms {[round(r * 1e3, 2) for r in c._rtts]}; fastest SYSTEM_TIME receipt - "
              f"gps {min(c._samples) * 1e3:+.2f} ms", flush=True)
        stop.set()
        await asyncio.wait_for(task, 20.0)


if __name__ == "__main__":
    asyncio.run(main())
