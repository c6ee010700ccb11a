"""The shapes every schema shares: one strict msgspec base and one 3-vector alias.

Why one base: the scenario, the fleet file and the companion config must reject unknown keys and
stay immutable alike; a second base would drift. ``omit_defaults`` only shortens what is written
back (``save_scenario``): a value left at its default is not repeated.
"""

from __future__ import annotations

import msgspec

__all__ = ["Strict", "Vec3"]

#: A 3-vector: local NED (m, m/s, m/s²), as its name says. (A triple read from a config or
#: scenario file is companion.scenario.Triple: the type the file is checked against.)
Vec3 = tuple[float, float, float]


class Strict(msgspec.Struct, forbid_unknown_fields=True, frozen=True, omit_defaults=True):
    """Base of every config/scenario struct: unknown keys are errors, instances are frozen."""
