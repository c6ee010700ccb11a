"""Fault injection from text: ``fleet-sim vehicles --fault`` and the stdin control channel.

A fault is ``VEHICLE:KIND[=ARGS]`` where VEHICLE is an instance number or ``all`` and ARGS are
comma-separated; ``--fault`` prefixes the time since start, ``T_S@VEHICLE:KIND[=ARGS]``:

    link_loss=DURATION_S        gps_loss[=on|off]          battery=REMAINING_PCT
    low_battery[=low|critical|emergency]                   wind=N,E,D[,GUST_STD[,GUST_TAU_S]]
    param=NAME,VALUE            reboot                     clock_rate=RATE
    clock_skew=SKEW_S

Each maps onto one call of :class:`sim.emulator.faults.Faults`; parsing errors are
ValueErrors that say what to write instead.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .faults import Faults

__all__ = ["FaultSpec", "parse_fault", "parse_timed_fault"]

_USAGE = ("expected VEHICLE:KIND[=ARGS] with VEHICLE a number or 'all' and KIND one of link_loss, gps_loss, "
          "battery, low_battery, wind, param, reboot, clock_rate, clock_skew")


@dataclass(frozen=True)
class FaultSpec:
    vehicle: int | None  # None: every vehicle
    kind: str
    apply: Callable[[Faults], None]
    at_s: float = 0.0


def _floats(args: list[str], low: int, high: int, kind: str) -> list[float]:
    if not low <= len(args) <= high:
        raise ValueError(f"{kind} takes {low}..{high} numbers, got {len(args)}")
    try:
        return [float(a) for a in args]
    except ValueError:
        raise ValueError(f"{kind}: not a number in {','.join(args)!r}") from None


def _action(kind: str, args: list[str]) -> Callable[[Faults], None]:
    if kind == "link_loss":
        (duration,) = _floats(args, 1, 1, kind)
        return lambda f: f.link_loss(duration)
    if kind == "gps_loss":
        state = (args or ["on"])[0]
        if state not in ("on", "off") or len(args) > 1:
            raise ValueError("gps_loss takes on or off")
        return lambda f: f.gps_loss(state == "on")
    if kind == "battery":
        (pct,) = _floats(args, 1, 1, kind)
        return lambda f: f.battery(pct)
    if kind == "low_battery":
        level = (args or ["low"])[0]
        if level not in ("low", "critical", "emergency") or len(args) > 1:
            raise ValueError("low_battery takes low, critical or emergency")
        return lambda f: f.low_battery(level)
    if kind == "wind":
        v = _floats(args, 3, 5, kind)
        gust, tau = (v[3:] + [0.0, 2.0][len(v) - 3:])[:2]
        return lambda f: f.wind((v[0], v[1], v[2]), gust, tau)
    if kind == "param":
        if len(args) != 2:
            raise ValueError("param takes NAME,VALUE")
        name, (value,) = args[0], _floats(args[1:], 1, 1, kind)
        return lambda f: f.set_param(name, value)
    if kind == "clock_rate":
        (rate,) = _floats(args, 1, 1, kind)
        return lambda f: f.clock_rate(rate)
    if kind == "clock_skew":
        (skew,) = _floats(args, 1, 1, kind)
        return lambda f: f.clock_skew(skew)
    if kind == "reboot":
        if args:
            raise ValueError("reboot takes no arguments")
        return lambda f: f.reboot()
    raise ValueError(_USAGE)


def parse_fault(text: str) -> FaultSpec:
    """``VEHICLE:KIND[=ARGS]``."""
    who, sep, what = text.strip().partition(":")
    if not sep or not what:
        raise ValueError(_USAGE)
    if who == "all":
        vehicle = None
    elif who.isdigit():
        vehicle = int(who)
    else:
        raise ValueError(f"vehicle must be a number or 'all', got {who!r}")
    kind, _, arg_text = what.partition("=")
    args = [a.strip() for a in arg_text.split(",")] if arg_text else []
    return FaultSpec(vehicle, kind, _action(kind, args))


def parse_timed_fault(text: str) -> FaultSpec:
    """``T_S@VEHICLE:KIND[=ARGS]``: T_S seconds after the fleet started."""
    when, sep, rest = text.partition("@")
    if not sep:
        raise ValueError("expected T_S@VEHICLE:KIND[=ARGS], e.g. 10@0:link_loss=3")
    try:
        at_s = float(when)
    except ValueError:
        raise ValueError(f"time {when!r} is not a number of seconds") from None
    if not 0.0 <= at_s < 1e7:
        raise ValueError(f"time {at_s} must be >= 0 s")
    spec = parse_fault(rest)
    return FaultSpec(spec.vehicle, spec.kind, spec.apply, at_s)
