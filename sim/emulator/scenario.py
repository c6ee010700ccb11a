"""Vehicle start positions out of a scenario file (TOML or JSON).

The scenario format belongs to the scenario runner; the emulator only needs
the starts, so it accepts the obvious spellings: a top-level ``starts_ned``
(or ``starts``) list of [n, e, d], or a list of tables under ``vehicles`` /
``drones`` / ``agents`` each with ``start_ned`` / ``start`` / ``position``.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

Vec3 = tuple[float, float, float]
_LIST_KEYS = ("starts_ned", "starts")
_TABLE_KEYS = ("vehicles", "drones", "agents")
_ENTRY_KEYS = ("start_ned", "start", "position")


def _vec3(value: Any) -> Vec3:
    values = [float(x) for x in value]
    if len(values) == 2:
        values.append(0.0)
    if len(values) != 3:
        raise ValueError(f"start {value!r} is not [north, east(, down)]")
    return values[0], values[1], values[2]


def load_starts(path: str | Path) -> list[Vec3]:
    """Start NED positions (metres, shared world frame) of every vehicle in the scenario."""
    p = Path(path)
    text = p.read_text()
    data: Any = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    tables = [data] + [data[k] for k in ("scenario", "formation") if isinstance(data.get(k), dict)]
    for table in tables:
        for key in _LIST_KEYS:
            if key in table:
                return [_vec3(v) for v in table[key]]
        for key in _TABLE_KEYS:
            entries = table.get(key)
            if isinstance(entries, list) and entries:
                for entry_key in _ENTRY_KEYS:
                    if all(isinstance(e, dict) and entry_key in e for e in entries):
                        return [_vec3(e[entry_key]) for e in entries]
    raise ValueError(f"{p}: no vehicle starts found (expected one of {_LIST_KEYS + _TABLE_KEYS})")
