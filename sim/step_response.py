"""Closed-loop responses of a PX4-like vehicle, measured over MAVSDK (no I/O of its own).

The same flights measure real PX4 SITL and the emulator, so their numbers can be compared:
``benchmarks/px4_step_response.py`` records the reference numbers from PX4, and
``tests/conformance/test_responses.py`` compares a backend with them.

Times are the vehicle's own (LOCAL_POSITION_NED ``time_boot_ms``, read with MAVSDK's
mavlink_direct plugin), not the wall clock: PX4 SITL in lockstep runs a few percent slower than
the wall clock here, and its physics, controllers and estimator all live in that time. The
setpoint changes are placed in vehicle time too (a flight step waits for the vehicle's clock).
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import AccelerationNed, OffboardAsync, PositionNedYaw, VelocityNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

__all__ = ["Drone", "Sample", "Recorder", "ResponseError", "hover_at", "velocity_step",
           "acceleration_step", "trajectory_track", "measure_all", "TRACK"]


class ResponseError(RuntimeError):
    """A flight could not be set up (no telemetry, no takeoff, offboard refused)."""


@dataclass
class Drone:
    """The MAVSDK plugins these flights use, on one autopilot."""

    system: Any
    telemetry: TelemetryAsync = field(init=False)
    action: ActionAsync = field(init=False)
    offboard: OffboardAsync = field(init=False)
    param: ParamAsync = field(init=False)
    direct: MavlinkDirectAsync = field(init=False)

    def __post_init__(self) -> None:
        self.telemetry = TelemetryAsync(self.system)
        self.action = ActionAsync(self.system)
        self.offboard = OffboardAsync(self.system)
        self.param = ParamAsync(self.system)
        self.direct = MavlinkDirectAsync(self.system)


@dataclass(frozen=True)
class Sample:
    """One LOCAL_POSITION_NED: vehicle time (s since boot), position (m), velocity (m/s), NED."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]


class Recorder:
    """Keeps every LOCAL_POSITION_NED the vehicle sends while it runs (an asyncio task)."""

    def __init__(self, drone: Drone) -> None:
        self._drone = drone
        self.samples: list[Sample] = []
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Recorder:
        self._task = asyncio.create_task(self._run())
        if not await self._wait(lambda: len(self.samples) >= 3, 5.0):
            raise ResponseError("no LOCAL_POSITION_NED within 5 s (mavlink_direct)")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass

    async def _run(self) -> None:
        stream: AsyncIterator[Any] = self._drone.direct.subscribe_message("LOCAL_POSITION_NED")
        async for m in stream:
            f = json.loads(m.fields_json)
            self.samples.append(Sample(f["time_boot_ms"] / 1000.0, (f["x"], f["y"], f["z"]),
                                       (f["vx"], f["vy"], f["vz"])))

    @staticmethod
    async def _wait(pred: Any, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred():
                return True
            await asyncio.sleep(0.01)
        return False

    @property
    def last(self) -> Sample:
        return self.samples[-1]

    async def until(self, t_s: float, timeout_s: float = 30.0) -> None:
        """Wait until the vehicle's clock has reached t_s."""
        if not await self._wait(lambda: self.samples[-1].t_s >= t_s, timeout_s):
            raise ResponseError(f"vehicle clock did not reach {t_s:.2f} s within {timeout_s} s")

    def at(self, t_s: float) -> Sample:
        """The sample nearest vehicle time t_s (linear interpolation between neighbours)."""
        s = self.samples
        lo = max((i for i, x in enumerate(s) if x.t_s <= t_s), default=0)
        hi = min(lo + 1, len(s) - 1)
        a, b = s[lo], s[hi]
        if b.t_s <= a.t_s:
            return a
        w = min(max((t_s - a.t_s) / (b.t_s - a.t_s), 0.0), 1.0)
        lerp = lambda p, q: tuple(x + w * (y - x) for x, y in zip(p, q))  # noqa: E731
        return Sample(t_s, lerp(a.pos_ned_m, b.pos_ned_m), lerp(a.vel_ned_mps, b.vel_ned_mps))  # type: ignore[arg-type]

    def between(self, t0_s: float, t1_s: float) -> list[Sample]:
        return [x for x in self.samples if t0_s <= x.t_s <= t1_s]


async def _wait_for(pred: Any, timeout_s: float, period_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if await pred():
            return True
        await asyncio.sleep(period_s)
    return False


async def hover_at(drone: Drone, altitude_m: float = 10.0, health_timeout_s: float = 30.0) -> None:
    """Healthy, armed, took off to altitude_m (MIS_TAKEOFF_ALT) and in Hold."""
    if not await _wait_for(drone.telemetry.health_all_ok, health_timeout_s):
        raise ResponseError(f"not healthy within {health_timeout_s} s: {await drone.telemetry.health()}")
    await drone.action.set_takeoff_altitude(altitude_m)
    await drone.action.arm()
    await drone.action.takeoff()

    async def hovering() -> bool:
        pv = await drone.telemetry.position_velocity_ned()
        return (await drone.telemetry.flight_mode() == FlightMode.HOLD
                and abs(pv.position.down_m + altitude_m) < 0.5 and abs(pv.velocity.down_m_s) < 0.2)
    if not await _wait_for(hovering, 40.0):
        raise ResponseError(f"no hover at {altitude_m} m within 40 s")


async def _offboard_hold(drone: Drone, rec: Recorder, settle_s: float) -> float:
    """Offboard with a zero-velocity setpoint, settled; returns the vehicle time then."""
    await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    # MAVSDK's is_active() is true as soon as a setpoint is set: the heartbeat's mode tells.
    if await drone.telemetry.flight_mode() != FlightMode.OFFBOARD:
        await drone.offboard.start()
    t = rec.last.t_s + settle_s
    await rec.until(t)
    return t


def _r(x: float) -> float:
    return round(x, 3)


async def velocity_step(drone: Drone, rec: Recorder, speed_mps: float = 3.0) -> dict[str, float]:
    """From a hover, a velocity setpoint of speed_mps north (0 east, 0 down, yaw 0).

    vn at 0.5/1/2/3/5 s after the step, the distance flown from 2 s to 5 s, and the largest vn."""
    await _offboard_hold(drone, rec, 3.0)
    await drone.offboard.set_velocity_ned(VelocityNedYaw(speed_mps, 0.0, 0.0, 0.0))
    t0 = rec.last.t_s
    await rec.until(t0 + 6.0)
    await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    out = {f"vn_{k}s_mps": _r(rec.at(t0 + k).vel_ned_mps[0]) for k in (0.5, 1, 2, 3, 5)}
    out["dist_2_5s_m"] = _r(rec.at(t0 + 5).pos_ned_m[0] - rec.at(t0 + 2).pos_ned_m[0])
    out["vn_max_mps"] = _r(max(s.vel_ned_mps[0] for s in rec.between(t0, t0 + 6)))
    await rec.until(rec.last.t_s + 5.0)  # brake
    return out


async def acceleration_step(drone: Drone, rec: Recorder, acc_mps2: float = 1.0,
                            hold_s: float = 3.0) -> dict[str, float]:
    """From a hover, an acceleration-only setpoint (MAVSDK set_acceleration_ned) of acc_mps2 east
    for hold_s, then a zero-velocity setpoint: the east speed gained (at 0.5, 1, 2 s and at the
    end), the distance, the height lost (no vertical control: the acceleration alone)."""
    t_start = await _offboard_hold(drone, rec, 3.0)
    s0 = rec.at(t_start)
    await drone.offboard.set_acceleration_ned(AccelerationNed(0.0, acc_mps2, 0.0))
    t0 = rec.last.t_s
    await rec.until(t0 + hold_s)
    await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    a, b = rec.at(t0), rec.at(t0 + hold_s)
    out = {
        "ve_gain_mps": _r(b.vel_ned_mps[1] - a.vel_ned_mps[1]),
        **{f"ve_{k}s_mps": _r(rec.at(t0 + k).vel_ned_mps[1] - a.vel_ned_mps[1]) for k in (0.5, 1, 2)},
        "dist_e_m": _r(b.pos_ned_m[1] - a.pos_ned_m[1]),
        "dz_m": _r(b.pos_ned_m[2] - s0.pos_ned_m[2]),
    }
    await rec.until(rec.last.t_s + 5.0)
    return out


# The tracked motion: along north from rest, accelerate at TRACK["acc"] to TRACK["speed"],
# cruise, brake at the same rate to rest; the altitude and east held.
TRACK = {"acc": 1.5, "speed": 4.0, "cruise_s": 2.0}


def _track_state(t: float) -> tuple[float, float, float]:
    """(position, velocity, acceleration) along the track at time t after its start."""
    a, v, c = TRACK["acc"], TRACK["speed"], TRACK["cruise_s"]
    ta = v / a
    if t <= 0:
        return 0.0, 0.0, 0.0
    if t < ta:
        return 0.5 * a * t * t, a * t, a
    x_a = 0.5 * a * ta * ta
    if t < ta + c:
        return x_a + v * (t - ta), v, 0.0
    x_c = x_a + v * c
    td = t - ta - c
    if td < ta:
        return x_c + v * td - 0.5 * a * td * td, v - a * td, -a
    return x_c + x_a, 0.0, 0.0


def track_duration_s() -> float:
    return 2.0 * TRACK["speed"] / TRACK["acc"] + TRACK["cruise_s"]


async def trajectory_track(drone: Drone, rec: Recorder, period_s: float = 0.05) -> dict[str, float]:
    """Stream set_position_velocity_acceleration_ned along TRACK (north) at 20 Hz, in vehicle time;
    the tracking error: largest and RMS horizontal distance to the setpoint, the along-track lag
    at cruise, and the overshoot past the end."""
    t_start = await _offboard_hold(drone, rec, 3.0)
    origin = rec.at(t_start).pos_ned_m
    await drone.offboard.set_position_ned(PositionNedYaw(origin[0], origin[1], origin[2], 0.0))
    await rec.until(rec.last.t_s + 2.0)
    t0 = rec.last.t_s
    end = t0 + track_duration_s()
    while True:
        t = rec.last.t_s
        x, v, a = _track_state(t - t0)
        await drone.offboard.set_position_velocity_acceleration_ned(
            PositionNedYaw(origin[0] + x, origin[1], origin[2], 0.0), VelocityNedYaw(v, 0.0, 0.0, 0.0),
            AccelerationNed(a, 0.0, 0.0))
        if t > end + 3.0:
            break
        await asyncio.sleep(period_s)
    errs, lags = [], []
    for s in rec.between(t0, end + 3.0):
        x, _, _ = _track_state(s.t_s - t0)
        dn, de = s.pos_ned_m[0] - origin[0] - x, s.pos_ned_m[1] - origin[1]
        errs.append(math.hypot(dn, de))
        ta = TRACK["speed"] / TRACK["acc"]
        if t0 + ta + 0.5 <= s.t_s <= t0 + ta + TRACK["cruise_s"]:
            lags.append(-dn)
    x_end = _track_state(1e9)[0]
    overshoot = max(s.pos_ned_m[0] - origin[0] - x_end for s in rec.between(end, end + 3.0))
    return {
        "err_max_m": _r(max(errs)),
        "err_rms_m": _r(math.sqrt(sum(e * e for e in errs) / len(errs))),
        "lag_cruise_m": _r(sum(lags) / len(lags)) if lags else float("nan"),
        "overshoot_m": _r(overshoot),
        "vn_max_mps": _r(max(s.vel_ned_mps[0] for s in rec.between(t0, end + 3.0))),
    }


async def measure_all(drone: Drone, altitude_m: float = 10.0) -> dict[str, dict[str, float]]:
    """Take off and fly the three responses one after the other; land afterwards is the caller's."""
    await hover_at(drone, altitude_m)
    async with Recorder(drone) as rec:
        return {
            "velocity_step": await velocity_step(drone, rec),
            "acceleration_step": await acceleration_step(drone, rec),
            "trajectory_track": await trajectory_track(drone, rec),
        }
