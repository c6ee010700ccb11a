"""Fault injection on one emulated vehicle: ``vehicle.faults``.

The faults are the ones a test of a PX4 companion needs, each producing what PX4 would show
and do (see README.md, "Fault injection"): a link that goes silent for a while, GPS loss,
a low battery, wind and gusts, a parameter change, a reboot.  Calls are thread-safe: they
only queue a change, which the vehicle applies at its next physics step (within one step,
4 ms at the default 250 Hz), so a test can drive faults from any thread while the fleet runs
in its own.  Bad arguments raise ValueError at once, naming what is wrong.
"""

from __future__ import annotations

import math
import queue
from collections.abc import Callable
from typing import Protocol

from companion.structs import Vec3

from .disturbances import WindConfig
from .failsafe import BATTERY_WARNING_CRITICAL, BATTERY_WARNING_EMERGENCY, BATTERY_WARNING_LOW
from .params import Params

__all__ = ["FaultTarget", "Faults"]

_LEVELS = {"low": BATTERY_WARNING_LOW, "critical": BATTERY_WARNING_CRITICAL,
           "emergency": BATTERY_WARNING_EMERGENCY}
_THRESHOLD = {"low": "BAT_LOW_THR", "critical": "BAT_CRIT_THR", "emergency": "BAT_EMERGEN_THR"}


class FaultTarget(Protocol):
    """What a vehicle offers the fault injector (applied on the vehicle's own clock)."""

    params: Params

    def apply_link_loss(self, duration_s: float) -> None: ...
    def apply_gps(self, ok: bool) -> None: ...
    def apply_battery(self, remaining: float) -> None: ...
    def apply_wind(self, config: WindConfig) -> None: ...
    def apply_param(self, name: str, value: float) -> None: ...
    def apply_reboot(self) -> bool: ...
    def apply_clock_rate(self, rate: float) -> None: ...
    def apply_clock_skew(self, skew_s: float) -> None: ...


def _finite(name: str, value: float, low: float, high: float) -> float:
    value = float(value)
    if not math.isfinite(value) or not low <= value <= high:
        raise ValueError(f"{name} must be a finite number in [{low:g}, {high:g}], got {value!r}")
    return value


class Faults:
    """The fault-injection handle of one vehicle."""

    def __init__(self, target: FaultTarget) -> None:
        self._target = target
        self._pending: queue.SimpleQueue[Callable[[], object]] = queue.SimpleQueue()

    def apply_pending(self) -> None:
        """Run the queued changes; the vehicle calls this at the start of each physics step
        (``empty()`` first: nearly every step has none, and a raised ``queue.Empty`` costs)."""
        while not self._pending.empty():
            self._pending.get_nowait()()

    def link_loss(self, duration_s: float) -> None:
        """Every link of the vehicle drops everything, both ways, for duration_s."""
        duration_s = _finite("duration_s", duration_s, 0.0, 3600.0)
        self._pending.put(lambda: self._target.apply_link_loss(duration_s))

    def gps_loss(self, on: bool = True) -> None:
        """on=True: the receiver loses its fix; on=False: the fix comes back."""
        ok = not bool(on)
        self._pending.put(lambda: self._target.apply_gps(ok))

    def battery(self, remaining_pct: float) -> None:
        """Set the remaining charge (it keeps draining from there).  A higher value than now is
        a fresh battery: PX4's latched warning level starts again."""
        remaining = _finite("remaining_pct", remaining_pct, 0.0, 100.0) / 100.0
        self._pending.put(lambda: self._target.apply_battery(remaining))

    def low_battery(self, level: str = "low") -> None:
        """Drop the charge just below PX4's threshold for level: "low" (BAT_LOW_THR),
        "critical" (BAT_CRIT_THR) or "emergency" (BAT_EMERGEN_THR)."""
        if level not in _LEVELS:
            raise ValueError(f"level must be one of {sorted(_LEVELS)}, got {level!r}")
        remaining = max(self._target.params[_THRESHOLD[level]] - 0.005, 0.0)
        self._pending.put(lambda: self._target.apply_battery(remaining))

    def wind(self, velocity_ned_mps: Vec3 = (0.0, 0.0, 0.0), gust_std_mps: float = 0.0,
             gust_time_constant_s: float = 2.0) -> None:
        """Mean wind (where the air moves to, local NED) plus Ornstein-Uhlenbeck gusts."""
        if len(velocity_ned_mps) != 3:
            raise ValueError("velocity_ned_mps must have 3 components (north, east, down)")
        mean = tuple(_finite("velocity_ned_mps", x, -50.0, 50.0) for x in velocity_ned_mps)
        config = WindConfig(mean_ned_mps=mean,  # type: ignore[arg-type]
                            gust_std_mps=_finite("gust_std_mps", gust_std_mps, 0.0, 20.0),
                            gust_time_constant_s=_finite("gust_time_constant_s", gust_time_constant_s, 0.05, 600.0))
        self._pending.put(lambda: self._target.apply_wind(config))

    def set_param(self, name: str, value: float) -> None:
        """Change a parameter as if a GCS had (PX4 then sends the new PARAM_VALUE on every link)."""
        if name not in self._target.params:
            raise ValueError(f"unknown PX4 parameter {name!r}")
        reason = self._target.params.spec(name).refusal(float(value))
        if reason:
            raise ValueError(reason)
        self._pending.put(lambda: self._target.apply_param(name, float(value)))

    def clock_rate(self, rate: float) -> None:
        """From now on the vehicle's boot clock (time_boot_ms, time_usec, TIMESYNC) runs at
        ``rate`` times the wall clock, as PX4 SITL's lockstep simulation time does on a busy
        machine (0.97 measured here) or a drifting oscillator; the physics stays on the wall."""
        rate = _finite("rate", rate, 0.5, 2.0)
        self._pending.put(lambda: self._target.apply_clock_rate(rate))

    def clock_skew(self, skew_s: float) -> None:
        """From now on the vehicle's GPS time (SYSTEM_TIME ``time_unix_usec``) is the wall
        clock plus ``skew_s``: seen from a companion on this host, its host clock is off by
        ``-skew_s`` against the vehicle's GPS time. A step, as a GPS time correction or a
        spoofer would make it (``-3600``: GPS time jumps back an hour). Range +-7200 s."""
        skew_s = _finite("skew_s", skew_s, -7200.0, 7200.0)
        self._pending.put(lambda: self._target.apply_clock_skew(skew_s))

    def reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN(1) as PX4 handles it: ignored while armed (PX4
        answers the command DENIED), else 0.4 s later the vehicle goes silent and boots afresh."""
        self._pending.put(self._target.apply_reboot)
