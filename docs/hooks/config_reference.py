"""MkDocs hook: the configuration and bus references, generated from the msgspec schemas.

A page that holds ``<!-- config-reference: scenario -->`` or ``<!-- config-reference: fleet -->``
gets one table per TOML table in its place; ``<!-- config-reference: bus -->`` gets the bus
payloads of ``companion/schema.py``, field by field in wire order, with the schema version.
Types, bounds and defaults are read from the schema classes (``companion/scenario.py``,
``companion/config.py``), the meaning of a key from the ``#:`` comment above its field there, else
from :data:`MEANINGS` below. A field with no
meaning fails the build, and the fleet file's tables are found from
:class:`companion.config.CompanionConfig`'s fields, so a new key or table cannot be left out.
"""

from __future__ import annotations

import inspect
import re
from pathlib import Path
from typing import Any

import msgspec
import msgspec.inspect as mi
from mkdocs.exceptions import PluginError

from companion import config, scenario, schema

#: Meanings of the fields whose schema carries no ``#:`` comment ("Class.field").
MEANINGS: dict[str, str] = {
    "ScenarioInfo.duration_s": "simulated (and flown) time of the scenario",
    "ScenarioInfo.dt_s": "simulator step and the decision's Δt",
    "ScenarioInfo.comm_delay_s": "age of the neighbour and obstacle observations (offline)",
    "ScenarioInfo.strategy": "§2.3 keeping or splitting inside each formation, or every vehicle "
                             "its own formation (`independent`)",
    "ScenarioInfo.arrival_radius_m": "a vehicle has arrived when this near its target",
    "ScenarioInfo.seed": "seed for anything random (wind, gusts, noise)",
    "Limits.v_min": "lower speed limit, m/s",
    "Limits.v_max": "upper speed limit, m/s",
    "Limits.accel_max": "the acceleration box A_u, m/s² per axis (north, east, down)",
    "Limits.accel_samples_per_axis": "grid of A_u per axis, plus zero (11: 1331 candidates)",
    "Limits.detection_range_m": "obstacles whose surface is farther are not seen",
    "Limits.d_safe_m": "§2.4 collision distance between vehicles",
    "Limits.d_th_m": "§2.4 a neighbour nearer than this is a sphere of radius `d_safe_m`",
    "Limits.horizon_s": "ours: ignore collisions later than this (none: the paper's infinite "
                        "cone)",
    "Limits.radius_margin_m": "ours: added to every radius (sensing error, own size)",
    "Limits.radius_growth_mps": "ours: radius added per second of an observation's age",
    "Limits.target_point": "ours: `paper`, Eq. 2.9's next position; `stopping`, where the "
                           "vehicle would stop braking per axis from it (no overshoot)",
    "Limits.extrapolate": "ours: dead-reckon observations by their age (members with their "
                          "last acceleration)",
    "Limits.formation_release_m": "ours: the formation dissolves when its centre is this near "
                                  "its targets' centre, so every member settles into its slot",
    "Limits.shape_gain": "ours: 1/s², pull toward the slot while the formation keeps one "
                         "acceleration (0: the paper's pure common acceleration)",
    "Limits.max_altitude_m": "ours: the ceiling of every candidate's stopping path, metres up "
                             "from d = 0 (none: no ceiling); a large negative `min_altitude_m` "
                             "(say -1000) switches the floor off",
    "VehicleSpec.id": "vehicle i is MAVLink system id i+1 and SITL instance i; unique",
    "VehicleSpec.start": "start, local NED m",
    "VehicleSpec.target": "goal, local NED m",
    "VehicleSpec.velocity": "initial velocity, m/s",
    "ObstacleSpec.radius_m": "the obstacle's radius",
    "ObstacleSpec.start": "where its constant-velocity track is at t = 0, local NED m",
    "ObstacleSpec.velocity": "its constant velocity, m/s",
    "Environment.wind_ned_mps": "mean wind, m/s",
    "Environment.gust_std_mps": "standard deviation of the gusts, m/s",
    "Environment.gust_time_constant_s": "time constant of the gusts",
    "Environment.position_noise_std_m": "noise on the reported position",
    "Environment.velocity_noise_std_mps": "noise on the reported velocity",
    "WaypointSpec.ned_m": "where the reference point goes, fleet frame, local NED m",
    "RouteSpec.waypoints": "the reference point's waypoints, in order (`[[routes.waypoints]]`)",
    "ZenohSettings.mode": "a Zenoh peer, or a client of the router it connects to (client "
                          "mode needs `connect`)",
    "ZenohSettings.tls_certificate": "this process's certificate (PEM)",
    "ZenohSettings.tls_private_key": "this process's private key (PEM)",
    "Control.reference_reset_mps": "a reference faster or slower than the vehicle by more than "
                                   "this is pulled back to it",
    "Mission.takeoff_alt_m": "takeoff altitude (the daemon sets PX4's `MIS_TAKEOFF_ALT`)",
    "Mission.on_arrival": "what the vehicle does at its target: keep its slot (still "
                          "avoiding) or land",
    "Mission.arrival_radius_m": "arrived when this near the target",
    "Mission.strategy": "as the scenario's `strategy`",
    "Overrides.target": "the vehicle's slot, fleet frame NED m",
    "Overrides.mavlink_url": "MAVSDK connection string; default `udpin://0.0.0.0:14540+id` "
                             "(PX4 SITL instance id)",
    "Overrides.callsign": "this vehicle's own ADS-B Out callsign, if it has one: never an "
                          "obstacle to the fleet",
    "AdsbSettings.radius_unmanned_m": "sphere radius of an uncrewed aircraft (see "
                                      "`radius_manned_m`)",
    "AdsbSettings.no_velocity_margin_m": "added to the radius of a report without a velocity",
    "AdsbSettings.pressure_altitude_margin_m": "added to the radius of a report with only a "
                                               "pressure altitude",
    "AdsbSettings.ignore_callsigns": "callsigns of the fleet's own ADS-B Out (see "
                                     "`ignore_icao`)",
    "GcsSettings.statustext_every_s": "a STATUSTEXT about the same threat at most this often, "
                                      "seconds",
    "GcsSettings.collision_every_s": "a COLLISION message about the same threat at most this "
                                     "often, seconds",
    "GcsSettings.component_id": "the MAVLink component id of that second component",
}

def _table_class(t: mi.Type) -> tuple[str, type] | None:
    """``("[", cls)`` for a table, ``("[[", cls)`` for a list of tables, else None."""
    if isinstance(t, mi.StructType):
        return "[", t.cls
    if isinstance(t, (mi.ListType, mi.VarTupleType)) and isinstance(t.item_type, mi.StructType):
        return "[[", t.item_type.cls
    return None


def _nested(bracket: str, name: str, cls: type) -> list[tuple[str, type]]:
    """``cls`` as the table ``name`` (``[name]`` or ``[[name]]``), then its own fields that
    are tables (``[[routes.waypoints]]``), depth first."""
    found = [(f"{bracket}{name}{']' * len(bracket)}", cls)]
    for f in mi.type_info(cls).fields:
        kind = _table_class(f.type)
        if kind:
            found += _nested(kind[0], f"{name}.{f.name}", kind[1])
    return found


def _tables() -> dict[str, list[tuple[str, type]]]:
    """The TOML tables of each file and the schema class that checks each, found from the
    schemas themselves. A scenario's are :class:`Scenario`'s fields. A fleet file's are
    :class:`FleetFile`'s; its free-form tables (``[control]`` and the like, merged with each
    vehicle's overrides) are checked as the same-named table of :class:`CompanionConfig`.
    A table both files share (``[limits]``, ``[[routes]]``) is shown once, with the scenario."""
    scenario_tables: list[tuple[str, type]] = []
    for f in mi.type_info(scenario.Scenario).fields:
        kind = _table_class(f.type)
        if kind:
            scenario_tables += _nested(kind[0], f.name, kind[1])
    shared = {cls for _, cls in scenario_tables}
    checked = {f.name: f.type.cls for f in mi.type_info(config.CompanionConfig).fields
               if isinstance(f.type, mi.StructType)}
    fleet_tables: list[tuple[str, type]] = []
    for f in mi.type_info(config.FleetFile).fields:
        kind = _table_class(f.type)
        if kind is None and isinstance(f.type, mi.DictType):
            if f.name not in checked:
                raise PluginError(f"config reference: the fleet file's [{f.name}] is checked by "
                                  f"no table of CompanionConfig; say in docs/hooks what checks it")
            kind = ("[", checked[f.name])
        if kind is None:
            raise PluginError(f"config reference: FleetFile.{f.name} is no table; add a rendering")
        if kind[1] not in shared:
            fleet_tables += _nested(kind[0], f.name, kind[1])
    return {"scenario": scenario_tables, "fleet": fleet_tables}


MARKER = re.compile(r"<!--\s*config-reference:\s*(\w+)\s*-->")


def _number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def _type(t: mi.Type) -> str:
    if isinstance(t, (mi.FloatType, mi.IntType)):
        name = "float" if isinstance(t, mi.FloatType) else "int"
        lo = f"> {_number(t.gt)}" if t.gt is not None else (
            f">= {_number(t.ge)}" if t.ge is not None else "")
        hi = f"< {_number(t.lt)}" if t.lt is not None else (
            f"<= {_number(t.le)}" if t.le is not None else "")
        bounds = ", ".join(b for b in (lo, hi) if b)
        return f"{name} ({bounds})" if bounds else name
    if isinstance(t, mi.BoolType):
        return "bool"
    if isinstance(t, mi.StrType):
        return "name (1-64 of letters, digits, `_ . -`)" if t.pattern == scenario.KEY_CHUNK_PATTERN \
            else ("string" if t.pattern is None else f"string matching `{t.pattern}`")
    if isinstance(t, mi.LiteralType):
        return "one of " + ", ".join(f"`{v}`" for v in t.values)
    if isinstance(t, mi.TupleType):
        items = {_type(i) for i in t.item_types}
        return f"[{len(t.item_types)} × {items.pop()}]" if len(items) == 1 else \
            "[" + ", ".join(_type(i) for i in t.item_types) + "]"
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        lo, hi = getattr(t, "min_length", None), getattr(t, "max_length", None)
        size = (f" ({lo or 0}-{hi})" if hi is not None else
                f" (at least {lo})" if lo else "")
        item = "tables" if isinstance(t.item_type, mi.StructType) else _type(t.item_type)
        return f"list{size} of {item}"
    if isinstance(t, mi.DictType):
        return "table"
    if isinstance(t, mi.NoneType):
        return "none"
    if isinstance(t, mi.UnionType):
        return " or ".join(_type(u) for u in t.types)
    if isinstance(t, mi.StructType):
        return "table"
    if isinstance(t, mi.BytesType):
        return "bytes"
    if isinstance(t, mi.AnyType):
        return "any"
    raise PluginError(f"config reference: no rendering for {t!r}; add one to "
                      f"docs/hooks/config_reference.py")


def _default(field: mi.Field) -> str:
    if field.required:
        return "required"
    value: Any = field.default if field.default is not msgspec.NODEFAULT else field.default_factory()
    if value is None:
        return "none"
    if isinstance(value, msgspec.Struct):
        return "see the table"
    if isinstance(value, (dict, list)) and not value:
        return "{}" if isinstance(value, dict) else "[]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return _number(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_number(v) for v in value) + "]"
    if isinstance(value, (str, bytes)):
        return f'"{value.decode() if isinstance(value, bytes) else value}"'
    return str(value)


def comments(cls: type) -> dict[str, str]:
    """The ``#:`` comment block right above each field of ``cls``'s own source."""
    found: dict[str, str] = {}
    block: list[str] = []
    for line in inspect.getsource(cls).splitlines()[1:]:
        stripped = line.strip()
        if stripped.startswith("#:"):
            block.append(stripped[2:].strip())
            continue
        m = re.match(r"\s{4}(\w+)\s*:", line)
        if m and block:
            found[m.group(1)] = " ".join(block)
        block = []
    return found


DOCS = Path(__file__).resolve().parents[1]


def _page_link(m: re.Match[str]) -> str:
    """``docs/page.md`` in a comment: a link to the page, while the page exists."""
    return f"[{m.group(1)}]({m.group(1)})" if (DOCS / m.group(1)).exists() else f"`docs/{m.group(1)}`"


def _rst_to_md(text: str) -> str:
    text = re.sub(r":\w+:`~?([^`]+)`", r"`\1`", text)
    text = re.sub(r"`*\bdocs/([\w-]+\.md)\b`*", _page_link, text)
    return text.replace("``", "`").replace('README "Security"', "[Security](security.md)")


def _override(cls: type, field: mi.Field) -> str | None:
    """A ``[[vehicles]]`` entry's table of the same name as a fleet-wide one overrides it."""
    tables = {f.name for f in mi.type_info(config.CompanionConfig).fields
              if isinstance(f.type, mi.StructType)}
    if cls is config.Overrides and isinstance(field.type, mi.DictType) and field.name in tables:
        return f"keys of `[{field.name}]` for this vehicle only"
    return None


def table(title: str, cls: type) -> str:
    own = comments(cls)
    info = mi.type_info(cls)
    rows = [f"### `{title}`", ""]
    if cls.__doc__:
        rows += [_rst_to_md(" ".join(cls.__doc__.split())), ""]
    rows += ["| key | type | default | meaning |", "|---|---|---|---|"]
    missing = []
    for field in info.fields:
        key = f"{cls.__name__}.{field.name}"
        meaning = own.get(field.name) or MEANINGS.get(key) or _override(cls, field)
        if meaning is None:
            missing.append(key)
            continue
        rows.append(f"| `{field.name}` | {_type(field.type)} | {_default(field)} | "
                    f"{_rst_to_md(meaning).replace('|', '&#124;')} |")
    if missing:
        raise PluginError(f"config reference: no meaning for {', '.join(missing)}: write a "
                          f"'#:' comment above the field in its schema module, or add it to "
                          f"MEANINGS in docs/hooks/config_reference.py")
    return "\n".join(rows) + "\n"


def _payload_table(cls: type) -> str:
    own = comments(cls)
    base = comments(schema._Payload)
    info = mi.type_info(cls)
    rows = [f"### `{cls.__name__}` (tag `{info.tag}`)", ""]
    if cls.__doc__:
        rows += [_rst_to_md(" ".join(cls.__doc__.split())), ""]
    rows += ["| # | field | type | default | meaning |", "|---|---|---|---|---|"]
    for i, field in enumerate(info.fields, start=1):
        meaning = own.get(field.name) or base.get(field.name) or ""
        rows.append(f"| {i} | `{field.name}` | {_type(field.type)} | {_default(field)} | "
                    f"{_rst_to_md(meaning).replace('|', '&#124;')} |")
    return "\n".join(rows) + "\n"


def bus_reference() -> str:
    """Every payload of the bus's union, in the order of ``companion.schema.Payload``."""
    payloads = [t.cls for t in mi.type_info(schema.Payload).types]
    head = (f"Schema version **{schema.SCHEMA_VERSION}** (`SCHEMA_VERSION`, the field `v` of "
            f"every payload). A payload is a MessagePack array `[tag, v, fields...]` in the "
            f"order below. Fields with a default may be missing from the end of the array: the "
            f"decoder fills in their defaults.\n")
    versions = _module_comment(schema, "SCHEMA_VERSION")
    if versions:
        head += f"\nWhat each version changed, and what a mixed fleet does: {_rst_to_md(versions)}\n"
    return head + "\n" + "\n".join(_payload_table(cls) for cls in payloads)


def _module_comment(module: object, name: str) -> str:
    """The ``#:`` comment block right above ``name = ...`` in ``module``'s source."""
    block: list[str] = []
    for line in inspect.getsource(module).splitlines():  # type: ignore[arg-type]
        if line.startswith("#:"):
            block.append(line[2:].strip())
        elif line.startswith(f"{name} ="):
            return " ".join(block)
        else:
            block = []
    return ""


def reference(which: str) -> str:
    if which == "bus":
        return bus_reference()
    tables = _tables()
    if which not in tables:
        raise PluginError(f"config reference: unknown '{which}' (one of {', '.join(tables)})")
    return "\n".join(table(title, cls) for title, cls in tables[which])


def on_page_markdown(markdown: str, **_: Any) -> str:
    return MARKER.sub(lambda m: reference(m.group(1)), markdown)


#: A Sphinx role in a docstring (``:class:`X```), as Markdown renders it in the API reference.
SPHINX_ROLE = re.compile(r":(?:class|func|mod|data|meth|attr|exc|obj):<code>~?")


def on_page_content(html: str, **_: Any) -> str:
    """The docstrings cite with Sphinx roles; on this site the name in code is the citation."""
    return SPHINX_ROLE.sub("<code>", html)
