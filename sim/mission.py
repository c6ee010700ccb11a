"""``fleet-sim mission``: mission control of one flight, a process of its own.

It joins the fleet's bus as a peer (``--connect`` a router), publishes the scenario's obstacle
tracks, records the whole bus into ``flight.mcap``, waits until every vehicle of the scenario
hovers at its start ("ready"), sends the mission go (``fleet/<fleet>/mission``, scenario t = 0
= ``t0``, repeated at 1 Hz so a restarted companion learns it too) and, after ``duration_s``
of scenario time, judges the recorded states (resampled onto a 20 Hz grid from ``t0``) with
:func:`sim.metrics.write_outputs`, as ``fleet-sim offline`` does.

``summary.json`` and ``live.json`` are always written, also when the flight fails: with the
reason (vehicles not ready in time, stopped by a signal, the bus lost) in ``faults``. Losing
the bus is logged at once (``bus_lost``/``bus_restored``), marked in the recording and named
in the summary; the session rejoins a restarted router by itself. Exit code 0 when nothing
collided and every vehicle arrived, 1 otherwise (2 for bad input, from the CLI).
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import zenoh

from companion.bus import Keys, zenoh_config
from companion.buslink import BusLink
from companion.commands import Answer, Commander
from companion.keys import fleet_of
from companion.logs import event, setup
from companion.monitor.codec import NOT_ADMITTED, BadSample
from companion.plausibility import Plausibility
from companion.scenario import Scenario
from companion.schema import SCHEMA_VERSION, DecisionMsg, MissionGo, VehicleState, encode
from companion.security import add_credential_arguments

from .metrics import Timing
from .obstacles import ObstaclePublisher
from .outputs import unflown_summary, write_outputs
from .router import settings
from .tether import parent_died, parent_gone
from .track import Track, scenario_obstacles, time_grid, track_from_states

__all__ = ["MissionOptions", "Mission", "READY_TIMEOUT_S", "agreement"]

READY_TIMEOUT_S = 90.0
#: How often the bus link is checked and the go repeated, seconds.
POLL_S, GO_EVERY_S = 0.05, 1.0
#: Listen this long past the end, so the states of the last grid point have arrived.
TAIL_S = 0.3
#: Why the flight stopped when the runner died without stopping it (SIGKILL, a crash): the
#: kernel's SIGTERM (the tether), or its pid gone.
RUNNER_KILLED = "the runner's death (killed: it never stopped the flight)"
#: After a SIGTERM the runner did not announce, how long its lifeline may take to end: the
#: kernel closes it when the runner's last thread is gone.
LIFELINE_WAIT_S = 5.0


@dataclass
class MissionOptions:
    obstacle_rate_hz: float = 20.0
    #: Added obstacle-track delay; None: the scenario's comm_delay_s.
    obstacle_delay_s: float | None = None
    #: Keep flying (and recording) this long after the scenario's duration_s.
    extra_time_s: float = 0.0
    ready_timeout_s: float = READY_TIMEOUT_S
    #: Print the fleet once a second on stdout.
    show: bool = False
    #: Publish the scenario's obstacle tracks; False: the fleet hears of the obstacles some
    #: other way (``fleet-sim run --obstacles adsb``), and the flight is still judged on them.
    publish_obstacles: bool = True


@dataclass
class _Heard:
    states: list[VehicleState] = field(default_factory=list)
    decisions: list[DecisionMsg] = field(default_factory=list)
    latest: dict[int, VehicleState] = field(default_factory=dict)
    bad_payloads: int = 0
    #: Samples of each fleet that is neither this one nor admitted: refused (never heard by a
    #: companion, which does not subscribe to them) and recorded as refused.
    refused_fleets: dict[str, int] = field(default_factory=dict)


class Mission:
    """One flight's mission control; :meth:`run` always writes the outputs."""

    def __init__(self, scenario: Scenario, out_dir: Path, fleet: str, connect: list[str],
                 options: MissionOptions = MissionOptions(), listen: list[str] | None = None,
                 credentials: Path | None = None, airspace: bool = False,
                 mode: Literal["peer", "client"] = "peer", admit: list[str] = ()) -> None:
        self.scenario, self.out_dir, self.opt = scenario, Path(out_dir), options
        self.keys = Keys(fleet)
        self.connect, self.listen, self.mode = connect, listen or [], mode
        #: A `companion pki` folder (None: insecure): mission control, the tracker and the
        #: recorder each speak with their own role's credentials, on sessions of their own.
        self.credentials = credentials
        #: The bus is an airspace shared with other fleets (their access control admits them).
        self.airspace = airspace
        #: The other fleets this fleet admits (``[fleet] admit``): every other fleet's traffic
        #: is counted in ``live.json`` (``refused_fleets``) and named in the faults.
        self.admit = list(admit)
        self.ids = [v.id for v in scenario.vehicles]
        self.heard = _Heard()
        self.t0_s: float | None = None
        self.faults: list[str] = []
        self.unready: list[int] = []
        #: Each vehicle's answer to the go command (``companion.commands``).
        self.go_answers: dict[int, str] = {}
        self.log = setup("fleet-sim.mission")
        #: Named in the faults when a stop signal ends the flight.
        self.stopped_by = "a signal"
        self._lock = threading.Lock()

    @property
    def duration_s(self) -> float:
        return self.scenario.scenario.duration_s + self.opt.extra_time_s

    # ---- bus (the recorder's thread: what it wrote, the flight is judged on) -----------------
    def _on_record(self, topic: str, record: object) -> None:
        with self._lock:
            if isinstance(record, VehicleState):
                self.heard.states.append(record)
                self.heard.latest[record.id] = record
            elif isinstance(record, DecisionMsg):
                self.heard.decisions.append(record)
            elif isinstance(record, BadSample) and record.reason.startswith(NOT_ADMITTED):
                fleet = str(fleet_of(record.key))
                self.heard.refused_fleets[fleet] = self.heard.refused_fleets.get(fleet, 0) + 1
            elif isinstance(record, BadSample):
                self.heard.bad_payloads += 1

    def _statuses(self) -> dict[int, str]:
        with self._lock:
            return {i: s.status if (s := self.heard.latest.get(i)) else "never heard"
                    for i in self.ids}

    # ---- the flight ------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> int:
        from companion.monitor.record import Recorder

        self.out_dir.mkdir(parents=True, exist_ok=True)
        s = self.scenario
        sessions = {role: zenoh.open(zenoh_config(
            settings(self.listen, self.connect, self.credentials, role, self.airspace), self.mode,
            self.keys.fleet, self.ids, self.admit)) for role in ("mission", "tracker", "monitor")}
        session = sessions["monitor"]
        # The states the summary is built from pass the recorder's plausibility gate (never
        # forged truth); mission control hears what the recorder wrote.
        recorder = Recorder(self.out_dir / "flight.mcap", self.keys.fleet, self.flight_metadata(),
                            plausibility=Plausibility(s.limits.v_max, s.limits.accel_max),
                            on_record=self._on_record, admitted=self.admit).attach(session)
        link = BusLink(session, self.log)
        commander = Commander(sessions["mission"], self.keys,
                              {v.id: v.formation or "" for v in s.vehicles})
        delay = s.scenario.comm_delay_s if self.opt.obstacle_delay_s is None \
            else self.opt.obstacle_delay_s
        obstacles = ObstaclePublisher(sessions["tracker"], self.keys, s, self.opt.obstacle_rate_hz,
                                      delay)
        event(self.log, "mission_started", fleet=self.keys.fleet, connect=self.connect,
              vehicles=self.ids)
        if self.opt.publish_obstacles:
            obstacles.start()
        else:
            event(self.log, "obstacle_tracks_off", obstacles=[o.id for o in s.obstacles],
                  why="--no-obstacle-tracks: the fleet learns of them otherwise (ADS-B); the "
                  "flight is judged on them all the same")
        try:
            if self._wait_ready(stop, link, recorder):
                self.t0_s = time.time() + 1.0
                obstacles.t0_s = self.t0_s
                event(self.log, "mission_go", t0_s=self.t0_s)
                self._go(commander)
                self._fly(stop, sessions["mission"], link, recorder)
        finally:
            if self.opt.publish_obstacles:
                obstacles.stop()
            commander.close()
            recorder.close()
            for role_session in sessions.values():
                role_session.close()
        self.faults += [o.describe(self.t0_s) for o in link.outages]
        summary = self.write_outputs()
        ok = summary["collisions"] == 0 and summary["all_arrived"]
        event(self.log, "mission_done", collisions=summary["collisions"],
              all_arrived=summary["all_arrived"], faults=self.faults)
        return 0 if ok else 1

    def _watch(self, now: float, link: BusLink, recorder: Any, stop: threading.Event) -> None:
        if parent_gone():  # the runner died and its SIGTERM did not arrive: stop the same way
            self.stopped_by = RUNNER_KILLED
            stop.set()
        change = link.poll(now)
        if change is not None:
            recorder.mark_bus(change == "bus_restored", *link.counts())

    def _wait_ready(self, stop: threading.Event, link: BusLink, recorder: Any) -> bool:
        deadline = time.time() + self.opt.ready_timeout_s
        next_show_s = 0.0
        while not stop.wait(POLL_S):
            now = time.time()
            self._watch(now, link, recorder, stop)
            statuses = self._statuses()
            if all(v == "ready" for v in statuses.values()):
                return True
            if self.opt.show and now >= next_show_s:
                print("waiting for ready: " + " ".join(f"{i}:{v}" for i, v in statuses.items()),
                      flush=True)
                next_show_s = now + 1.0
            if now > deadline:
                self.unready = [i for i, v in statuses.items() if v != "ready"]
                self.faults.append(f"not every vehicle ready within {self.opt.ready_timeout_s:g} "
                                   f"s: " + ", ".join(f"{i} {statuses[i]}" for i in self.unready)
                                   + "; no mission go was sent")
                event(self.log, "not_ready", vehicles=self.unready, why=self.faults[-1])
                return False
        self.faults.append(f"stopped by {self.stop_reason()} before the mission go")
        return False

    def _go(self, commander: Commander) -> None:
        """The go as ``companion mission go`` sends it (every vehicle answers within its 1 s,
        before t0); the MissionGo repeated at 1 Hz in flight then tells a restarted companion
        the same t0. A refusal is a fault; a missing answer is said in ``live.json``."""
        _, answers = commander.command("go", t_effective_s=self.t0_s)
        self.go_answers = {a.vehicle: _answer_text(a) for a in answers}
        event(self.log, "mission_go_answers", answers=self.go_answers)
        for a in answers:
            if a.ack is not None and not a.ack.accepted:
                self.faults.append(f"vehicle {a.vehicle} refused the go: {a.ack.reason}")

    def _fly(self, stop: threading.Event, session: zenoh.Session, link: BusLink,
             recorder: Any) -> None:
        end_s = self.t0_s + self.duration_s + TAIL_S
        next_go_s = next_show_s = 0.0
        while (now := time.time()) < end_s:
            if now >= next_go_s:
                session.put(self.keys.mission, encode(MissionGo(SCHEMA_VERSION, self.t0_s)))
                next_go_s = now + GO_EVERY_S
            self._watch(now, link, recorder, stop)
            if self.opt.show and now >= next_show_s:
                self._show(now)
                next_show_s = now + 1.0
            if stop.wait(POLL_S):
                self.faults.append(f"stopped by {self.stop_reason()} at t = {now - self.t0_s:.1f} s "
                                   f"of {self.duration_s:g} s")
                return

    def stop_reason(self) -> str:
        """Who stopped the flight. A SIGTERM the runner did not announce on the lifeline,
        which then ends, is the kernel's for the runner's death: the runner was killed."""
        if self.stopped_by == "SIGTERM" and parent_died(LIFELINE_WAIT_S):
            self.stopped_by = RUNNER_KILLED
        return self.stopped_by

    def _show(self, now: float) -> None:
        with self._lock:
            latest = dict(self.heard.latest)
        cells = []
        for vid, target in zip(self.ids, (v.target for v in self.scenario.vehicles)):
            s = latest.get(vid)
            if s is None:
                cells.append(f"{vid}:-")
                continue
            dist = float(np.linalg.norm(np.subtract(s.position_ned_m, target)))
            cells.append(f"{vid}:{s.status[:6]} n={s.position_ned_m[0]:6.1f} "
                         f"e={s.position_ned_m[1]:5.1f} to_go={dist:5.1f}")
        print(f"t={now - self.t0_s:5.1f}s  " + " | ".join(cells), flush=True)

    # ---- outputs -----------------------------------------------------------------------------
    def track(self) -> Track:
        """The recorded states resampled (linear) onto the grid t = 0, 0.05, ... from t0."""
        s = self.scenario
        t = time_grid(self.duration_s)
        with self._lock:
            states = list(self.heard.states)
        return track_from_states(t, self.t0_s, states, scenario_obstacles(s, t), self.ids,
                                 [v.target for v in s.vehicles])

    def flight_metadata(self) -> dict[str, str]:
        """What ``fleet-sim report`` needs beyond the bus to judge the recording as this run."""
        s = self.scenario
        return {"scenario": s.name, "d_safe_m": repr(s.limits.d_safe_m),
                "arrival_radius_m": repr(s.scenario.arrival_radius_m),
                "duration_s": repr(self.duration_s)}

    def live_stats(self) -> dict[str, Any]:
        flying = [d for d in self.heard.decisions
                  if self.t0_s is not None and d.t_s >= self.t0_s]
        latency_ms = np.array([d.latency_s for d in flying]) * 1e3
        compute_ms = np.array([d.compute_s for d in flying]) * 1e3
        expected = len(self.ids) * self.duration_s / self.scenario.scenario.dt_s

        def pct(x: np.ndarray, q: float) -> float | None:
            return round(float(np.percentile(x, q)), 3) if x.size else None

        return {
            "decisions": len(flying),
            "decisions_expected": int(expected) if self.t0_s is not None else 0,
            "latency_ms": {"median": pct(latency_ms, 50), "p99": pct(latency_ms, 99)},
            "compute_ms": {"median": pct(compute_ms, 50), "p99": pct(compute_ms, 99)},
            "basis": {b: sum(d.basis == b for d in flying) for b in ("formation", "individual", "none")},
            "infeasible": sum(not d.feasible for d in flying),
            "agreement": agreement(flying, {v.id: v.formation or "" for v in self.scenario.vehicles}),
            "rows_recomputed": sum(d.rows_recomputed for d in flying),
            "bad_payloads": self.heard.bad_payloads,
            "refused_fleets": dict(self.heard.refused_fleets),
            "unready": self.unready,
            "go_answers": {str(v): text for v, text in self.go_answers.items()},
            "faults": self.faults,
        }

    def write_outputs(self) -> dict[str, Any]:
        s = self.scenario
        with self._lock:
            refused = dict(self.heard.refused_fleets)
        if refused:
            self.faults.append(
                "traffic under fleet names this fleet does not admit was refused (not heard by "
                "any companion; recorded on monitor/bad_samples): " + ", ".join(
                    f"{fleet!r} {n} samples" for fleet, n in sorted(refused.items()))
                + ". A replay, a misconfigured fleet on this bus, or forgery under another "
                  "fleet's name")
        if self.stopped_by == RUNNER_KILLED:
            self.faults.append("the runner was killed, so no process waited for the flight's "
                               "others: exit_codes in live.json holds mission control's alone "
                               "(each other part got SIGTERM from the kernel; see logs/)")
        if self.t0_s is None:
            summary = unflown_summary(self.out_dir, s.name, self.ids, self.faults, self.unready)
        else:
            flying = [d for d in self.heard.decisions if d.t_s >= self.t0_s]
            timing = Timing(len(flying), float(sum(d.compute_s for d in flying)),
                            max(time.time() - self.t0_s, 0.0))
            summary = write_outputs(self.track(), self.out_dir, s.name, s.limits.d_safe_m,
                                    s.scenario.arrival_radius_m, timing, faults=self.faults,
                                    unready=self.unready)
        live = self.live_stats()
        if self.stopped_by == RUNNER_KILLED:  # the runner adds everyone's when it lives
            live["exit_codes"] = {"mission": 0 if summary["collisions"] == 0
                                  and summary["all_arrived"] else 1}
        (self.out_dir / "live.json").write_text(json.dumps(live, indent=2) + "\n")
        return summary


def _answer_text(answer: Answer) -> str:
    if answer.ack is None:
        return "no answer"
    return ("accepted" if answer.ack.accepted else "refused") + f": {answer.ack.reason}"


def agreement(decisions: list[DecisionMsg], formation_of: dict[int, str]) -> dict[str, Any]:
    """How often the members of a group agreed, observed across processes: the formation
    decisions of groups of more than one member, grouped by (snapshot time, formation, group)
    (``formation_of``: each vehicle's formation); a member
    tick agrees when its common acceleration is the one most members of its group flew.
    ``fraction`` is agreeing / ticks (None without any such tick)."""
    groups: dict[tuple[float, str, int], list[tuple[float, float, float]]] = {}
    for d in decisions:
        if d.basis == "formation" and d.group_size > 1:
            key = (round(d.snapshot_t_s, 3), formation_of.get(d.id, ""), d.group)
            groups.setdefault(key, []).append(
                d.common_accel_ned_mps2)
    ticks = sum(len(g) for g in groups.values())
    agreeing = sum(max(g.count(a) for a in set(g)) for g in groups.values())
    return {"ticks": ticks, "agreeing": agreeing,
            "fraction": round(agreeing / ticks, 5) if ticks else None}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from companion.argtypes import bounded_float

    parser.add_argument("scenario", help="scenario TOML file (see config/scenarios/)")
    parser.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                        help="the fleet's router (or a peer), e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="also listen here, e.g. tcp/127.0.0.1:0, so peers can link to mission "
                        "control directly (a router does not forward between peers)")
    parser.add_argument("--mode", choices=("peer", "client"), default="peer",
                        help="Zenoh mode (default peer); client: every sample goes through the "
                        "router connected to, as on a ground station of separate hosts")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--fleet", help="fleet name (default: the scenario's name)")
    parser.add_argument("--obstacle-rate-hz", type=bounded_float(0.0, 1000.0, above=True),
                        default=20.0, help="obstacle track publish rate (default 20)")
    parser.add_argument("--obstacle-delay-s", type=bounded_float(0.0, 10.0), default=None,
                        help="added obstacle track delay (default: the scenario's comm_delay_s)")
    parser.add_argument("--extra-time-s", type=bounded_float(0.0, 3600.0), default=0.0,
                        help="keep flying this long after the scenario's duration_s")
    parser.add_argument("--ready-timeout-s", type=bounded_float(0.0, 3600.0, above=True),
                        default=READY_TIMEOUT_S, help="give up waiting for every vehicle to be "
                        f"ready after this long (default {READY_TIMEOUT_S:g})")
    parser.add_argument("--show", action="store_true", help="print the fleet once a second")
    parser.add_argument("--no-obstacle-tracks", action="store_true",
                        help="publish no obstacle tracks (the fleet hears of the scenario's "
                        "obstacles otherwise, e.g. as ADS-B); the flight is judged on them")
    add_credential_arguments(parser)


def main_from_args(args: argparse.Namespace) -> int:
    import msgspec

    from companion.config import ConfigError, FleetInfo
    from companion.scenario import load_scenario

    from .router import set_on_signals

    scenario = load_scenario(args.scenario)
    fleet = args.fleet or scenario.name
    try:
        msgspec.convert({"name": fleet}, FleetInfo)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"fleet-sim mission: --fleet {fleet!r}: {exc}; names are Zenoh key "
                          f"chunks (letters, digits, '_', '.', '-')") from exc
    endpoints = settings(args.listen, args.connect, args.credentials, "mission", args.airspace)
    if args.mode == "client" and endpoints.listen:
        raise ConfigError("fleet-sim mission: --listen needs --mode peer (a Zenoh client does not "
                          "listen; it reaches everyone through its router)")
    mission = Mission(scenario, Path(args.out), fleet, endpoints.connect, MissionOptions(
        args.obstacle_rate_hz, args.obstacle_delay_s, args.extra_time_s, args.ready_timeout_s,
        args.show, not args.no_obstacle_tracks), endpoints.listen, args.credentials, args.airspace,
        args.mode, args.admit)
    stop = threading.Event()

    def note(signum: int) -> None:
        mission.stopped_by = signal.Signals(signum).name

    set_on_signals(stop, note)
    return mission.run(stop)
