"""A recording judged by the simulators' yardstick: MCAP -> :class:`sim.track.Track` ->
``summary.json``, ``trajectory.csv`` and figures (:func:`sim.outputs.write_outputs`).

The track is built as ``fleet-sim run`` builds its own (:func:`sim.track.track_from_states`, the same
grid from the mission go ``t0`` and the same gap rule), from the recorded vehicle states and
obstacle tracks, both by measurement time. What the bus does not carry comes from the
recording's ``flight`` metadata (``fleet-sim run`` writes it) or from the caller: the scenario
name, ``d_safe_m``, the arrival radius and the duration (default: up to the last state).

What the numbers do not cover is in the summary's ``faults``: a truncated recording (no MCAP
footer: the recorder was killed; judged up to its last whole chunk) and the recorder's own bus
outages (``BusLink`` records: only direct peer links carried samples meanwhile); each
vehicle's ``gaps_s`` names the times it was not observed.

The operator's commands and every vehicle's answer (``MissionCommand``, ``CommandAck``) are
listed apart, in ``commands.json`` (:func:`recording_commands`; the summary keeps the keys of a
live run's): when each was heard, its action, sequence number and formations, and who accepted
or refused it with the reason; a vehicle of an addressed formation whose answer the recording
lacks is named under ``unanswered``.

Targets are the ones the vehicles published after the go (before it, a vehicle's target is its
start). Obstacles are the tracks as the fleet heard them, not the scenario's truth: for a real
flight there is nothing else.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from companion.keys import fleet_of
from companion.monitor.codec import BusLink
from companion.monitor.record import Recording, RecordingError, read_recording
from companion.scenario import Limits
from companion.schema import CommandAck, MissionCommand, MissionGo, ObstacleTrack, VehicleState

from .outputs import write_outputs
from .track import GRID_DT_S, Track, time_grid, track_from_states, tracked_obstacles

DEFAULT_ARRIVAL_RADIUS_M = 2.0
#: The report's list of commands and answers, in its output directory.
COMMANDS_FILE = "commands.json"


class ReportError(ValueError):
    """A recording that cannot be judged (no mission go, no vehicle)."""


#: How every fault and error about a cut-off recording begins (``fleet-sim report`` exits 1 on it).
TRUNCATED = "recording truncated"


def _cut(rec: Recording) -> str:
    return "" if rec.complete else (f"{TRUNCATED} (no MCAP footer: the recorder was killed or "
                                    f"the file cut; {len(rec.messages)} whole messages before "
                                    f"the cut): ")


def recording_track(rec: Recording, duration_s: float | None = None) -> Track:
    states = [m.record for m in rec.messages if isinstance(m.record, VehicleState)]
    tracks = [m.record for m in rec.messages if isinstance(m.record, ObstacleTrack)]
    go = next((m.record for m in rec.messages if isinstance(m.record, MissionGo)), None)
    if go is None:
        raise ReportError(f"{_cut(rec)}no MissionGo in the recording: scenario t=0 is unknown")
    if not states:
        raise ReportError(f"{_cut(rec)}no vehicle state in the recording")
    fleets = sorted({fleet_of(m.topic) or "" for m in rec.messages
                     if isinstance(m.record, VehicleState)})
    if len(fleets) > 1:  # a monitor's recording of the airspace: ids of fleets may clash
        raise ReportError(f"the recording holds {len(fleets)} fleets ({', '.join(fleets)}); a "
                          "report judges one fleet: record it with `companion monitor --fleet "
                          "NAME --record FILE`")
    t0_s = go.t0_s
    if duration_s is None:
        last_s = max(s.t_meas_s for s in states) - t0_s
        duration_s = math.floor(last_s / GRID_DT_S + 1e-9) * GRID_DT_S
    t = time_grid(duration_s)
    return track_from_states(t, t0_s, states, tracked_obstacles(t, t0_s, tracks))


def recording_faults(rec: Recording, t0_s: float | None) -> list[str]:
    """What the recording itself says it is missing: its end, and the recorder's outages."""
    def at(t_s: float) -> str:
        return f"t = {t_s - t0_s:.1f} s" if t0_s is not None else f"wall {t_s:.1f}"

    faults = []
    lost_s: float | None = None
    for m in rec.messages:
        if isinstance(m.record, BusLink) and not m.record.connected:
            lost_s = m.recv_s
        elif isinstance(m.record, BusLink) and lost_s is not None:
            faults.append(f"recorder lost the bus at {at(lost_s)} for {m.recv_s - lost_s:.1f} s: "
                          f"only direct peer links (if any) carried samples meanwhile")
            lost_s = None
    if lost_s is not None:
        faults.append(f"recorder lost the bus at {at(lost_s)} and never got it back")
    if not rec.complete:
        last_s = rec.messages[-1].recv_s if rec.messages else None
        faults.append(f"{TRUNCATED} (no MCAP footer: the recorder was killed or the file cut); "
                      "judged up to its last whole chunk" + (f", at {at(last_s)}" if last_s else "")
                      + ": not a whole flight, so not a pass")
    return faults


def recording_commands(rec: Recording, t0_s: float | None) -> list[dict[str, Any]]:
    """Every command of the recording by sequence number, with its answers (see the module
    doc). Times are scenario times (s after the go) when ``t0_s`` is known, else wall clock;
    ``t_s`` is when the command was received (its first answer's, if the command itself is
    not in the recording: ``heard`` false)."""
    def at(t: float) -> float:
        return round(t - t0_s if t0_s is not None else t, 3)

    formation_of: dict[int, str] = {}
    for m in rec.messages:
        if isinstance(m.record, VehicleState):
            formation_of[m.record.id] = m.record.formation
    commands: dict[int, tuple[MissionCommand | None, float]] = {}
    answers: dict[int, dict[int, tuple[CommandAck, float]]] = {}
    for m in rec.messages:
        r = m.record
        if isinstance(r, MissionCommand) and commands.get(r.seq, (None,))[0] is None:
            commands[r.seq] = (r, m.recv_s)
        elif isinstance(r, CommandAck):
            answers.setdefault(r.seq, {}).setdefault(r.id, (r, m.recv_s))  # the first counts
            commands.setdefault(r.seq, (None, m.recv_s))
    listed = []
    for seq in sorted(commands):
        command, recv_s = commands[seq]
        got = answers.get(seq, {})
        action = command.action if command is not None else next(iter(got.values()))[0].action
        if command is None:
            addressed = set(got)
        else:
            unknown = any(f not in formation_of.values() for f in command.formations)
            addressed = {v for v, f in formation_of.items()
                         if not command.formations or unknown or f in command.formations}
        listed.append({
            "t_s": at(recv_s), "seq": seq, "action": action, "heard": command is not None,
            "formations": list(command.formations) if command is not None else None,
            "t_effective_s": at(command.t_effective_s) if command is not None else None,
            "answers": [{"vehicle": v, "accepted": a.accepted, "reason": a.reason,
                         "status": a.status, "t_s": at(t)} for v, (a, t) in sorted(got.items())],
            "unanswered": sorted(addressed - set(got))})
    return listed


def command_line(c: dict[str, Any]) -> str:
    """One command of :func:`recording_commands` as a line for the terminal."""
    formations = "?" if c["formations"] is None else ", ".join(
        f or "(unnamed)" for f in c["formations"]) or "all"
    accepted = [str(a["vehicle"]) for a in c["answers"] if a["accepted"]]
    parts = [f"accepted {','.join(accepted)}"] if accepted else []
    parts += [f"vehicle {a['vehicle']} REFUSED: {a['reason']}" for a in c["answers"]
              if not a["accepted"]]
    parts += [f"no answer recorded from {','.join(map(str, c['unanswered']))}"] \
        if c["unanswered"] else []
    return (f"t = {c['t_s']:.1f} s: {c['action']} seq {c['seq']} (formations: {formations})"
            + ("" if c["heard"] else " (the command itself not recorded)") + ": "
            + ("; ".join(parts) or "no answer recorded"))


def report(path: Path, out_dir: Path, scenario: str | None = None, d_safe_m: float | None = None,
           arrival_radius_m: float | None = None, duration_s: float | None = None) -> dict[str, Any]:
    """Write the report of recording ``path`` into ``out_dir``; returns the summary."""
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        raise ReportError(str(exc)) from exc
    meta = rec.metadata.get("flight", {})

    def pick(given: float | None, key: str, default: float | None) -> float | None:
        return given if given is not None else float(meta[key]) if key in meta else default

    track = recording_track(rec, pick(duration_s, "duration_s", None))
    go = next((m.record for m in rec.messages if isinstance(m.record, MissionGo)), None)
    summary = write_outputs(track, Path(out_dir), scenario or meta.get("scenario", Path(path).stem),
                            pick(d_safe_m, "d_safe_m", Limits().d_safe_m),
                            pick(arrival_radius_m, "arrival_radius_m", DEFAULT_ARRIVAL_RADIUS_M),
                            faults=recording_faults(rec, go.t0_s if go else None))
    commands = recording_commands(rec, go.t0_s if go else None)
    (Path(out_dir) / COMMANDS_FILE).write_text(json.dumps(commands, indent=2) + "\n")
    return summary
