"""The terminal view: one row per vehicle of a :meth:`FleetModel.snapshot`, rendered by rich.

Rows with an alarm are bold red, gone vehicles dim red: an operator scanning the screen sees
the trouble first, and a vehicle that left stays listed as gone instead of vanishing.
"""

from __future__ import annotations

from typing import Any

from rich.table import Table
from rich.text import Text

COLUMNS = ("id", "status", "mode", "arm", "N E D m", "v m/s", "to tgt m", "obstacle d/clr m",
           "neighbour d/clr m", "decision g/p", "cpu ms", "age s", "link", "alarms")
NUMERIC = {"N E D m", "v m/s", "to tgt m", "cpu ms", "age s"}


def _num(x: float | None, fmt: str = "{:.1f}") -> str:
    return "-" if x is None else fmt.format(x)


def _near(near: dict[str, Any] | None) -> str:
    if near is None:
        return "-"
    return f"{near['id']} {near['distance_m']:.1f}/{near['clearance_m']:+.1f}"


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
        _near(v["nearest_obstacle"]), _near(v["nearest_neighbour"]),
        "-" if d is None else f"{'ok' if d['feasible'] else 'INFEASIBLE'} {d['group']}/{d['part']}",
        "-" if d is None else _num(d["compute_ms"], "{:.2f}"),
        _num(v["age_s"]), f"{link['health']} {link['rate_hz']:.0f} Hz",
        ", ".join(v["alarms"]),
    ]


def render(snap: dict[str, Any]) -> Table:
    """The whole screen: title (fleet, mission time, counts), rows, errors as the caption."""
    mission = snap["mission"]
    clock = "no mission go yet" if mission is None or mission["time_s"] is None \
        else f"t = {mission['time_s']:.1f} s"
    table = Table(title=f"fleet {snap['fleet']} - {clock} - {len(snap['vehicles'])} vehicles, "
                        f"{snap['alarms']} alarming - {snap['messages']} messages",
                  title_justify="left", caption_justify="left", expand=False)
    for name in COLUMNS:
        table.add_column(name, no_wrap=True, justify="right" if name in NUMERIC else "left")
    for v in snap["vehicles"]:
        style = "dim red" if v["link"]["health"] == "gone" else "bold red" if v["alarms"] else ""
        table.add_row(*_row(v), style=style)
    errors = snap["errors"]
    if errors["total"]:
        parts = [f"{key}: " + ", ".join(f"{reason} x{n}" for reason, n in reasons.items())
                 for key, reasons in errors["by_key"].items()]
        table.caption = Text(f"{errors['total']} bad samples - " + "; ".join(parts[:6])
                             + (" ..." if len(parts) > 6 else ""), style="yellow")
    return table
