"""The fleet bus's key layout, in one place: built, parsed, subscribed to and renamed here only.

A public interface (documented in README.md, "The fleet bus"): every key of a fleet lives under
``fleet/<fleet>/``: ``vehicles/<id>/state``, ``vehicles/<id>/decision``, ``obstacles/<id>``,
``mission``, ``command`` (an operator's :class:`~companion.schema.MissionCommand`),
``vehicles/<id>/ack`` (each vehicle's answer) and the liveliness tokens ``alive/<id>``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["ALL_FLEETS", "ALL_FLEETS_ALIVE", "ALL_FLEETS_OBSTACLES", "ALL_FLEETS_STATES",
           "KeyKind", "Keys", "fleet_of", "parse_any", "watched_keys"]

#: What a fleet key carries; the id is a vehicle's (state, decision, alive), an obstacle's, or
#: empty (mission).
KeyKind = Literal["state", "decision", "ack", "obstacle", "mission", "command", "alive"]
_ROOT = "fleet"
#: Every vehicle state of every fleet on the network (a companion hears only the fleets it
#: admits: :attr:`Keys.all_states` of each).
ALL_FLEETS_STATES = f"{_ROOT}/*/vehicles/*/state"
#: Every obstacle track of every fleet (an admitted fleet's tracks are avoided too).
ALL_FLEETS_OBSTACLES = f"{_ROOT}/*/obstacles/*"
#: Every sample of every fleet, and every fleet's liveliness tokens: what a monitor of the whole
#: airspace hears.
ALL_FLEETS = f"{_ROOT}/**"
ALL_FLEETS_ALIVE = f"{_ROOT}/*/alive/*"


def fleet_of(key: str) -> str | None:
    """The fleet a key belongs to (``fleet/<fleet>/...``); None for a key outside ``fleet/``."""
    parts = key.split("/", 2)
    return parts[1] if len(parts) == 3 and parts[0] == _ROOT and parts[1] else None


def parse_any(key: str) -> tuple[str, KeyKind, str] | None:
    """``(fleet, kind, id)`` of a key of any fleet; None for any other key."""
    fleet = fleet_of(key)
    where = Keys(fleet).parse(key) if fleet is not None else None
    return None if where is None or fleet is None else (fleet, *where)


@dataclass(frozen=True)
class Keys:
    """The key expressions of one fleet."""

    fleet: str

    @property
    def prefix(self) -> str:
        return f"{_ROOT}/{self.fleet}/"

    def state(self, vehicle: int | str) -> str:
        return f"{self.prefix}vehicles/{vehicle}/state"

    def decision(self, vehicle: int | str) -> str:
        return f"{self.prefix}vehicles/{vehicle}/decision"

    def obstacle(self, obstacle: str) -> str:
        return f"{self.prefix}obstacles/{obstacle}"

    def alive(self, vehicle: int | str) -> str:
        return f"{self.prefix}alive/{vehicle}"

    def ack(self, vehicle: int | str) -> str:
        return f"{self.prefix}vehicles/{vehicle}/ack"

    @property
    def mission(self) -> str:
        return f"{self.prefix}mission"

    @property
    def command(self) -> str:
        return f"{self.prefix}command"

    @property
    def all_acks(self) -> str:
        return self.ack("*")

    # ---- wildcard subscriptions ------------------------------------------------------------
    @property
    def everything(self) -> str:
        """Every sample of the fleet (liveliness tokens are not samples: see :attr:`alive_all`)."""
        return f"{self.prefix}**"

    @property
    def vehicles(self) -> str:
        """Every vehicle's state and decision."""
        return f"{self.prefix}vehicles/*/*"

    @property
    def all_states(self) -> str:
        """Every vehicle's state (what a companion avoids, of an admitted fleet)."""
        return f"{self.prefix}vehicles/*/state"

    @property
    def all_obstacles(self) -> str:
        return f"{self.prefix}obstacles/*"

    @property
    def alive_all(self) -> str:
        return self.alive("*")

    # ---- parsing -----------------------------------------------------------------------------
    def parse(self, key: str) -> tuple[KeyKind, str] | None:
        """``(kind, id)`` of one of this fleet's keys; None for any other key."""
        if not key.startswith(self.prefix):
            return None
        parts = key[len(self.prefix):].split("/")
        if len(parts) == 3 and parts[0] == "vehicles" and parts[2] in ("state", "decision", "ack"):
            return parts[2], parts[1]  # type: ignore[return-value]
        if len(parts) == 2 and parts[0] == "obstacles":
            return "obstacle", parts[1]
        if len(parts) == 2 and parts[0] == "alive":
            return "alive", parts[1]
        if parts == ["mission"]:
            return "mission", ""
        if parts == ["command"]:
            return "command", ""
        return None

    def rename(self, key: str) -> str:
        """A key of any fleet moved under this fleet (a replay under another name); keys outside
        ``fleet/`` are left as they are."""
        parts = key.split("/", 2)
        if len(parts) < 3 or parts[0] != _ROOT:
            return key
        return f"{self.prefix}{parts[2]}"


def watched_keys(fleet: str | None) -> tuple[str, str]:
    """What a listener of one fleet, or (None) of every fleet, subscribes to: its samples and
    its liveliness tokens."""
    if fleet is None:
        return ALL_FLEETS, ALL_FLEETS_ALIVE
    keys = Keys(fleet)
    return keys.everything, keys.alive_all
