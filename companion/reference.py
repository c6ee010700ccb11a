"""The reference a vehicle's setpoints fly, and how far the vehicle trails it (pure, no I/O).

PX4 tracks a trajectory setpoint with a lag (real PX4's SIH quadcopter: about 0.4 s). A
setpoint a small step ahead of the measured state is one PX4 already lags behind, and its
position loop holds the vehicle back: real PX4 settled at 1.8 m/s for a v_max of 5. The
reference integrates the decided accelerations instead, so it leads the vehicle by its lag: it
is where the vehicle will be ``lag_s`` from now, which is why decisions for it look at the world
that much later. Deciding on the measured state instead, a lagging vehicle overshoots every
stop (a 6 s limit cycle of +-1.8 m around the target on real PX4).

The companion's daemon (:mod:`companion.daemon`) and the offline simulator's PX4-like airframes
(:mod:`sim.offline`) both fly this law, so an offline flight on a lagging airframe is the
companion's flight without the processes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Reference", "ReferenceLaw", "TrackingLag", "TrackingError"]

Vec = NDArray[np.float64]
#: Position (m) and velocity (m/s) of the reference at the next tick, fleet frame.
Reference = tuple[Vec, Vec]


@dataclass(frozen=True)
class ReferenceLaw:
    """The reference's rules: one tick of ``period_s``, speed within ``v_max_mps``, and the
    bounds (``reset_m``, ``reset_mps``) beyond which a reference that has left the vehicle is
    pulled back onto them."""

    period_s: float
    v_max_mps: float
    reset_m: float = 3.0
    reset_mps: float = 2.5

    def planned_state(self, reference: Reference | None, pos_now: Vec, vel_now: Vec,
                      lag_s: float) -> tuple[Vec, Vec, tuple[float, float] | None]:
        """The state this tick decides for: the reference the setpoints fly, and, when it had
        to be pulled back, how far off it was (m, m/s), else None.

        The reference starts from the measured state extrapolated by the lag at the first
        setpoint (``reference`` None). One that has left the vehicle by more than the reset
        bounds is pulled back onto them, not restarted: a vehicle at its own limits (PX4's SIH
        quadcopter tops out near 10 m/s) is then driven at them, where a restart each time lost
        the lead and the speed with it. The position bound is counted from the stretch between
        where the vehicle is and where it will be: a vehicle that tracks better than the lag
        says is not pulled for it."""
        ahead_m = vel_now * lag_s
        if reference is None:
            return pos_now + ahead_m, vel_now, None
        ref_pos, ref_vel = reference
        nearest_m = nearest_on_segment(ref_pos, pos_now, pos_now + ahead_m)
        off_m = float(np.linalg.norm(ref_pos - nearest_m))
        off_mps = float(np.linalg.norm(ref_vel - vel_now))
        if off_m <= self.reset_m and off_mps <= self.reset_mps:
            return ref_pos, ref_vel, None
        keep_m = min(1.0, self.reset_m / off_m) if off_m > 0.0 else 1.0
        keep_mps = min(1.0, self.reset_mps / off_mps) if off_mps > 0.0 else 1.0
        return (nearest_m + (ref_pos - nearest_m) * keep_m,
                vel_now + (ref_vel - vel_now) * keep_mps, (off_m, off_mps))

    def advance(self, pos_plan: Vec, vel_plan: Vec, accel: Vec) -> Reference:
        """The reference one period on under ``accel``, its speed within ``v_max``."""
        dt_s = self.period_s
        a = np.asarray(accel, dtype=float)
        return (pos_plan + vel_plan * dt_s + 0.5 * a * dt_s * dt_s,
                speed_capped(vel_plan + a * dt_s, self.v_max_mps))

    def setpoint(self, pos_plan: Vec, vel_plan: Vec, accel: Vec) -> tuple[Vec, Vec, Vec]:
        """The setpoint for ``accel`` decided on the planned state (fleet frame): position and
        velocity of the reference half a period ahead, and ``accel`` as feed-forward. PX4
        holds a setpoint until the next one; taken mid-period, its errors over the period
        average out; late, it brakes towards the planned point instead of accelerating on."""
        h_s = 0.5 * self.period_s
        a = np.asarray(accel, dtype=float)
        return (pos_plan + vel_plan * h_s + 0.5 * a * h_s * h_s,
                speed_capped(vel_plan + a * h_s, self.v_max_mps), a)


class TrackingLag:
    """How far (s) the vehicle trails the reference its setpoints fly: given, or measured as
    the reference's lead along the vehicle's velocity, ``(ref - pos) . v / |v|^2``, averaged
    over ``window_s`` of flight faster than ``MIN_SPEED_MPS`` (slower, the ratio is noise)."""

    MIN_SPEED_MPS = 1.0
    MAX_LAG_S = 1.0
    TOLD_STEP_S = 0.1

    def __init__(self, fixed_s: float | None, period_s: float, window_s: float = 2.0) -> None:
        self.fixed = fixed_s is not None
        self.lag_s = fixed_s if fixed_s is not None else 0.0
        self._alpha = min(1.0, period_s / window_s)
        self._told_s = self.lag_s

    def observe(self, lead_m: Vec, vel_mps: Vec) -> bool:
        """One tick's lead; True when the estimate moved ``TOLD_STEP_S`` from the last told."""
        speed2 = float(vel_mps @ vel_mps)
        if self.fixed or speed2 < self.MIN_SPEED_MPS ** 2:
            return False
        sample_s = min(self.MAX_LAG_S, max(0.0, float(lead_m @ vel_mps) / speed2))
        self.lag_s += self._alpha * (sample_s - self.lag_s)
        if abs(self.lag_s - self._told_s) < self.TOLD_STEP_S:
            return False
        self._told_s = self.lag_s
        return True


class TrackingError:
    """How far the vehicle misses the reference it was to be at: each tick, the distance
    between where the vehicle is and where the reference of ``lag_s`` ago said it would be now
    (the reference decided for then, moved on at its velocity). The largest over a window
    of ``window_s``, the window sliding by halves so that one miss is remembered at least
    half a window and at most a whole one."""

    def __init__(self, period_s: float, window_s: float = 10.0) -> None:
        self._period_s = period_s
        self._half_ticks = max(1, int(round(0.5 * window_s / period_s)))
        self._refs: list[tuple[float, Vec, Vec]] = []
        self._now_max = 0.0
        self._last_max = 0.0
        self._ticks = 0

    @property
    def error_m(self) -> float:
        """The largest miss in the last window (0 before any)."""
        return max(self._now_max, self._last_max)

    def observe(self, t_s: float, pos_now: Vec, ref_pos: Vec, ref_vel: Vec, lag_s: float) -> None:
        """One tick at ``t_s``: the vehicle is at ``pos_now``; the reference this tick decides
        for is (``ref_pos``, ``ref_vel``), where the vehicle should be at ``t_s + lag_s``."""
        self._refs.append((t_s + lag_s, np.array(ref_pos, dtype=float),
                           np.array(ref_vel, dtype=float)))
        due = [r for r in self._refs if r[0] <= t_s]
        if due:
            t_ref, p, v = due[-1]
            miss = float(np.linalg.norm(p + v * (t_s - t_ref) - pos_now))
            self._now_max = max(self._now_max, miss)
            self._refs = [r for r in self._refs if r[0] > t_s]
        self._ticks += 1
        if self._ticks >= self._half_ticks:
            self._last_max, self._now_max, self._ticks = self._now_max, 0.0, 0


def nearest_on_segment(point: Vec, a: Vec, b: Vec) -> Vec:
    ab = b - a
    length2 = float(ab @ ab)
    t = 0.0 if length2 == 0.0 else min(1.0, max(0.0, float((point - a) @ ab) / length2))
    return a + t * ab


def speed_capped(velocity_mps: Vec, v_max_mps: float) -> Vec:
    speed = float(np.linalg.norm(velocity_mps))
    return velocity_mps * (v_max_mps / speed) if speed > v_max_mps else velocity_mps
