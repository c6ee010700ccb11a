"""Diagnostic: does real PX4 follow the companion's trajectory-setpoint law?

Run: .venv/bin/python benchmarks/px4_setpoint_law.py [law|chatter|hold]

One PX4 SITL instance ($PX4_SITL_DIR, else ../shared/px4-sitl) takes off to ~10 m; then
pymavlink streams, at 20 Hz, the setpoint ``companion.daemon._trajectory`` sends: position
p + v h + a h^2/2, velocity v + a h, acceleration a as feed-forward (h = 25 ms, half a tick),
p and v PX4's own latest LOCAL_POSITION_NED. ``law``: a = (3, 0, 0) m/s^2 for 4 s, then 0 for
2 s. ``chatter``: north 3 with east and down switching between +-3 every tick or so, as the
decisions of a short_keeping flight on PX4 did. Prints PX4's position and velocity twice a
second. An ideal vehicle would be at 12 m/s after 4 s of ``law``.
"""
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil

from sim.px4sitl import Px4Instance, find_px4_sitl, free_instances

mode = sys.argv[1] if len(sys.argv) > 1 else "law"
i = free_instances(1)[0]
root = Path(__file__).resolve().parents[1]
sitl = find_px4_sitl(os.environ.get("PX4_SITL_DIR") or root.parent / "shared" / "px4-sitl")

px4 = Px4Instance(sitl, i, Path(tempfile.mkdtemp(prefix="px4-law-")))
px4.start(60)
m = mavutil.mavlink_connection(px4.pymavlink_url, source_system=245)
m.wait_heartbeat(timeout=10)
sysid = px4.system_id
m.mav.command_long_send(sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # arm
time.sleep(0.5)
m.mav.command_long_send(sysid, 1, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan, 498.0)  # takeoff
state = {}
def pump(dt):
    end = time.time() + dt
    while time.time() < end:
        msg = m.recv_match(type=["LOCAL_POSITION_NED"], blocking=True, timeout=0.05)
        if msg:
            state["lp"] = msg
pump(12)
lp = state["lp"]
print("after takeoff", round(lp.z, 2))
h = 0.025
def send(a):
    lp = state["lp"]
    p = (lp.x + lp.vx*h + 0.5*a[0]*h*h, lp.y + lp.vy*h + 0.5*a[1]*h*h, lp.z + lp.vz*h + 0.5*a[2]*h*h)
    v = (lp.vx + a[0]*h, lp.vy + a[1]*h, lp.vz + a[2]*h)
    if mode == "hold":
        p, v, a = (lp.x, lp.y, -10.0), (0, 0, 0), (0, 0, 0)
    # type_mask: ignore yaw and yaw rate only (position, velocity and acceleration all used)
    m.mav.set_position_target_local_ned_send(0, sysid, 1, 1, 0b0000_1100_0000_0000, *p, *v, *a, 0, 0)
for _ in range(20):
    pump(0.05)
    send((0, 0, 0))
m.mav.command_long_send(sysid, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)  # offboard
t0 = time.time()
last = 0
while time.time() - t0 < 6:
    pump(0.05)
    a = (3.0, 0.0, 0.0) if time.time() - t0 < 4 else (0.0, 0.0, 0.0)
    if mode == "chatter":
        k = int((time.time() - t0) / 0.05)
        a = (3.0, 3.0 if k % 2 else -3.0, 3.0 if k % 3 else -3.0) if time.time() - t0 < 4 else (0, 0, 0)
    send(a)
    if time.time() - last > 0.5:
        lp = state["lp"]
        last = time.time()
        print(f"t={time.time()-t0:4.1f} n={lp.x:6.2f} vn={lp.vx:5.2f} ve={lp.vy:5.2f} vd={lp.vz:5.2f}")
px4.stop()
