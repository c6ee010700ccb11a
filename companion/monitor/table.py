"""The terminal view: one row per vehicle of a :meth:`FleetModel.snapshot`, rendered by rich.

Rows with an alarm are bold red, gone vehicles dim red: an operator scanning the screen sees
the trouble first, and a vehicle that left stays listed as gone instead of vanishing. Watching
the airspace (every fleet), a ``fleet`` column comes first and the title lists each fleet
(``lost`` once all its vehicles are gone); a neighbour of another fleet is named ``fleet/id``.
A ``formation`` column follows the id once any vehicle names one (a fleet flying only its
unnamed formation needs none).

Once any vehicle's fence is known, a ``fence clr m`` column follows the neighbour's: the
signed distance to the nearest edge of the fence it flies (negative: outside, an alarm).

Below it (:func:`render_screen`), one row per formation: the waypoint as "i of n", the ETA,
the last command and who accepted or refused it, and the fence ("inclusion 4 vertices,
1 exclusion, margin 1 m" and where it comes from). What the bus does not tell is "—"
(:mod:`companion.monitor.model` says where each number comes from), never a guess.
"""

from __future__ import annotations

from typing import Any

from rich.console import Group
from rich.table import Table
from rich.text import Text

COLUMNS = ("id", "status", "mode", "arm", "N E D m", "v m/s", "to tgt m", "obstacle d/clr m",
           "neighbour d/clr m", "decision g/p", "cpu ms", "age s", "clock ms", "link", "alarms")
NUMERIC = {"N E D m", "v m/s", "to tgt m", "cpu ms", "age s", "clock ms", "fence clr m"}
UNKNOWN = "—"


def _num(x: float | None, fmt: str = "{:.1f}") -> str:
    return "-" if x is None else fmt.format(x)


def _near(near: dict[str, Any] | None, fleet: str) -> str:
    """``id d/clr``; a vehicle or obstacle of another fleet is named ``fleet/id``."""
    if near is None:
        return "-"
    name = near["id"] if near["fleet"] == fleet else f"{near['fleet']}/{near['id']}"
    return f"{name} {near['distance_m']:.1f}/{near['clearance_m']:+.1f}"


def _formation(v: dict[str, Any]) -> str:
    return "-" if v["formation"] is None else v["formation"] or "(unnamed)"


def _row(v: dict[str, Any]) -> list[str]:
    d = v["decision"]
    link = v["link"]
    pos = v["position_ned_m"]
    status = v["status"] or "-"
    if status == "gone" and v["last_status"]:
        status = f"gone (was {v['last_status']})"
    return [
        str(v["id"]), status, v["mode"] or "-",
        "-" if v["armed"] is None else ("yes" if v["armed"] else "no"),
        "-" if pos is None else " ".join(f"{x:.1f}" for x in pos),
        _num(v["speed_mps"]), _num(v["distance_to_target_m"]),
        _near(v["nearest_obstacle"], v["fleet"]), _near(v["nearest_neighbour"], v["fleet"]),
        "-" if d is None else f"{'ok' if d['feasible'] else 'INFEASIBLE'} {d['group']}/{d['part']}",
        "-" if d is None else _num(d["compute_ms"], "{:.2f}"),
        _num(v["age_s"]), _clock_cell(v["clock"]), f"{link['health']} {link['rate_hz']:.0f} Hz",
        ", ".join(v["alarms"]),
    ]


def _clock_cell(clock: dict[str, Any] | None) -> str:
    """Host minus GPS time, ms (``-``: not measured); ``gps`` when stamps are on GPS time."""
    if clock is None or clock["offset_ms"] is None:
        return "-"
    return f"{clock['offset_ms']:+.1f}" + (" gps" if clock["time_base"] == "gps" else "")


def _clock(mission: dict[str, Any] | None) -> str:
    return "no mission go yet" if mission is None or mission["time_s"] is None \
        else f"t = {mission['time_s']:.1f} s"


def _title(snap: dict[str, Any]) -> str:
    """Fleet and mission time, or (the airspace) every fleet with its own clock or ``lost``."""
    counts = (f"{len(snap['vehicles'])} vehicles, {snap['alarms']} alarming - "
              f"{snap['messages']} messages")
    if snap["fleet"] is not None:
        return f"fleet {snap['fleet']} - {_clock(snap['mission'])} - {counts}"
    fleets = ", ".join(f"{f['name']} " + ("lost" if f["health"] == "lost" else _clock(f["mission"]))
                       for f in snap["fleets"]) or "none heard yet"
    return f"airspace - {len(snap['fleets'])} fleets: {fleets} - {counts}"


def render(snap: dict[str, Any]) -> Table:
    """The whole screen: title (fleet(s), mission time, counts), rows, errors as the caption."""
    table = Table(title=_title(snap), title_justify="left", caption_justify="left", expand=False)
    airspace = snap["fleet"] is None
    named = any(v["formation"] for v in snap["vehicles"])
    fenced = any(v.get("fence") for v in snap["vehicles"])
    at = COLUMNS.index("neighbour d/clr m") + 1
    columns = [*(["fleet"] if airspace else []), "id", *(["formation"] if named else []),
               *COLUMNS[1:at], *(["fence clr m"] if fenced else []), *COLUMNS[at:]]
    for name in columns:
        table.add_column(name, no_wrap=True, justify="right" if name in NUMERIC else "left")
    for v in snap["vehicles"]:
        style = "dim red" if v["link"]["health"] == "gone" else "bold red" if v["alarms"] else ""
        cells = _row(v)
        if fenced:
            cells.insert(at, fence_clearance_cell(v.get("fence")))
        table.add_row(*([v["fleet"]] if airspace else []), cells[0],
                      *([_formation(v)] if named else []), *cells[1:], style=style)
    errors = snap["errors"]
    if errors["total"]:
        parts = [f"{key}: " + ", ".join(f"{reason} x{n}" for reason, n in reasons.items())
                 for key, reasons in errors["by_key"].items()]
        table.caption = Text(f"{errors['total']} bad samples - " + "; ".join(parts[:6])
                             + (" ..." if len(parts) > 6 else ""), style="yellow")
    return table


def waypoint_cell(f: dict[str, Any]) -> str:
    """``i of n`` (``n`` "—" when the route in force is not known here); ``(members
    differ)`` when not every member publishes the same route and waypoint."""
    w = f["waypoint"]
    if w is None:
        return UNKNOWN
    n = UNKNOWN if w["n"] is None else str(w["n"])
    return f"{w['i']} of {n}" + ("" if w["agree"] else " (members differ)")


def eta_cell(f: dict[str, Any]) -> str:
    eta = f["eta"]
    if eta["s"] is not None:
        return f"{eta['s']:.1f} s"
    return UNKNOWN + (f" ({eta['why']})" if eta["why"] else "")


def command_cell(f: dict[str, Any]) -> str:
    c = f["command"]
    if c is None:
        return UNKNOWN
    return f"{c['action']} seq {c['seq']}, {c['age_s']:.1f} s ago" + (
        "" if c["heard"] else " (only its answers heard)")


def answers_cell(f: dict[str, Any]) -> str:
    """Who accepted, who refused (grouped by reason) and whose answer was not heard."""
    c = f["command"]
    if c is None:
        return UNKNOWN
    accepted = [str(a["id"]) for a in c["answers"] if a["accepted"] is True]
    refused: dict[str, list[str]] = {}
    for a in c["answers"]:
        if a["accepted"] is False:
            refused.setdefault(a["reason"], []).append(str(a["id"]))
    silent = [str(a["id"]) for a in c["answers"] if a["accepted"] is None]
    parts = [f"accepted {','.join(accepted)}"] if accepted else []
    parts += [f"REFUSED {','.join(ids)}: {reason}" for reason, ids in refused.items()]
    parts += [f"no answer heard {','.join(silent)}"] if silent else []
    return "; ".join(parts)


def fence_clearance_cell(fence: dict[str, Any] | None) -> str:
    """Signed distance to the fence's nearest edge (``-``: no fence known or none)."""
    if fence is None or fence["clearance_m"] is None:
        return "-"
    return f"{fence['clearance_m']:+.1f}"


def fence_cell(f: dict[str, Any]) -> str:
    """``inclusion 4 vertices, 1 exclusion, margin 1 m (command 7)``; ``no fence``; "—" when
    unknown; ``members differ`` with each member's source when they fly different fences."""
    fence = f.get("fence")
    if fence is None:
        return UNKNOWN
    if not fence["zones"]:
        text = "no fence"
    else:
        parts = [f"inclusion {'+'.join(map(str, fence['inclusion_vertices']))} vertices"
                 ] if fence["inclusion_vertices"] else []
        if fence["inclusion_circles"]:
            parts.append(f"{fence['inclusion_circles']} inclusion circles")
        n = fence["exclusions"]
        parts.append(f"{n} exclusion{'' if n == 1 else 's'}")
        parts.append(f"margin {fence['margin_m']:g} m")
        text = ", ".join(parts)
    text += f" ({fence['source']}" + (", from_px4: PX4's plan at setup not on the bus"
                                      if fence["from_px4"] else "") + ")"
    if not fence["agree"]:
        text += "; MEMBERS DIFFER: " + ", ".join(
            f"{m['id']} {m['source'] or UNKNOWN}" for m in fence["members"])
    return text


def render_formations(snap: dict[str, Any]) -> Table | None:
    """One row per formation (None: no formation heard yet); a refusal makes the row yellow."""
    formations = snap.get("formations") or []
    if not formations:
        return None
    airspace = snap["fleet"] is None
    table = Table(title="formations", title_justify="left", expand=False)
    for name in [*(["fleet"] if airspace else []), "formation", "members", "waypoint", "ETA",
                 "last command", "answers", "fence"]:
        table.add_column(name, no_wrap=name not in ("answers", "fence"), overflow="fold")
    for f in formations:
        c = f["command"]
        table.add_row(*([f["fleet"]] if airspace else []), f["name"] or "(unnamed)",
                      ",".join(map(str, f["members"])), waypoint_cell(f), eta_cell(f),
                      command_cell(f), answers_cell(f), fence_cell(f),
                      style="yellow" if (c is not None and c["refused"])
                      or (f.get("fence") is not None and not f["fence"]["agree"]) else "")
    return table


def render_screen(snap: dict[str, Any]) -> Group:
    """The vehicles' table and, below it, the formations'."""
    formations = render_formations(snap)
    return Group(render(snap), *([formations] if formations is not None else []))
