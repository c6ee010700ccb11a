"""A geofence uploaded to PX4 during the flight, taken by the formation (``[fence] from_px4``).

How a change is seen: PX4 sends MISSION_CURRENT once a second on every link, and its
``fence_id`` extension is the CRC-32 of the stored geofence plan (0: none), so an upload on the
ground station's link is seen on the companion's within about a second. MAVSDK's own
``mission_raw.subscribe_mission_changed`` does not fire for a geofence plan (measured with
MAVSDK 4.1 on PX4 SITL v1.17.0-alpha1 and on the emulator: a fence uploaded on the GCS link
changed ``fence_id`` within 1 s, and ``mission_changed`` never fired), so this module reads
MISSION_CURRENT itself (MAVSDK's ``mavlink_direct``) and downloads the plan when ``fence_id``
changes: no polling, no download while nothing changes.

The formation's rule: one fence, switched on one tick. The leader (the lowest live member id,
:func:`companion.px4mission.leader_of`) downloads its PX4's new plan and, unless it is refused,
publishes it as a ``fence`` :class:`~companion.schema.MissionCommand` with the fleet file's
``[operator]`` mission-role credential; every member checks it (its own position, the targets
of the route in force), answers it, and flies it from the command's effective time. Why not
each member its own PX4's fence: the fence is one of the parameters every member decides the
formation's plan with; members with different fences compute different plans for each other
(the agreement is lost, silently, and only while their PX4s differ), and each would switch on
its own tick. A fence uploaded to a member that does not lead is not taken: the member logs it
and tells its ground station (STATUSTEXT) which vehicle leads.

What the leader refuses (a STATUSTEXT ``Fence refused: ...`` to its ground station, a log line,
nothing published, nothing changes): a plan that is no fence (:class:`FenceRefused`), a fence
that excludes the last heard position of a live member, or a target of the route in force.
A member still refuses by its own check (its own position, which it knows best); the others
then fly the new fence and it keeps the old one, which the answers show
(``companion mission``'s and the monitor's). A cleared plan (``fence_id`` 0) means the fleet
file's ``[fence]`` again, as at setup. Becoming the leader publishes nothing: only a change of
the leader's own plan during the flight does.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .avoidance import Fence
from .geofence import (
    FenceRefused,
    download_px4_fence,
    fence_refusal,
    fence_summary,
    fence_to_flat,
)
from .logs import event
from .routes import route_problems

__all__ = ["FenceWatcher", "fence_id_of", "leader_problems"]

log = logging.getLogger("companion.fencewatch")

#: How often the watcher looks for a new ``fence_id`` (it arrives at 1 Hz).
LOOK_EVERY_S = 0.25
#: A download that failed (every try of :func:`download_px4_fence`) is started again this
#: much later, for as long as the plan is not taken.
RETRY_S = 2.0
#: The longest wait for a geofence download (MAVSDK retries each message itself).
DOWNLOAD_TIMEOUT_S = 10.0
#: The fence command acts this long after it is sent; answers are awaited this long (as the
#: leader's mission commands, :mod:`companion.px4mission`).
LEAD_S, ANSWER_S, HEAR_S = 1.0, 2.0, 2.0
#: STATUSTEXT severities (common.xml).
MAV_SEVERITY_WARNING, MAV_SEVERITY_INFO = 4, 6


def fence_id_of(fields_json: str) -> int | None:
    """MISSION_CURRENT's ``fence_id`` (as MAVSDK's ``mavlink_direct`` gives the fields), None
    when it is missing or not a number."""
    try:
        value = json.loads(fields_json).get("fence_id")
    except (ValueError, AttributeError):
        return None
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def leader_problems(fence: Fence | None, positions: Mapping[str, Sequence[float] | None],
                    route: Any) -> list[str]:
    """Why the leader does not publish ``fence``: it excludes one of the members' heard
    ``positions`` (name -> n, e, d), or a target of ``route`` (a
    :class:`companion.routes.FormationRoute`) from its current waypoint on."""
    problems = []
    if (why := fence_refusal(fence, positions)) is not None:
        problems.append(why)
    if fence is not None:
        problems += route_problems(route.route, route.floor_m, route.ceiling_m,
                                   first=route.progress.index, fence=fence)
    return problems


def short_reason(fence: Fence | None, positions: Mapping[int, Sequence[float]]) -> str:
    """The leader's refusal in a STATUSTEXT's few characters: the member farthest out, or
    that a target in force is outside."""
    if fence is not None and positions:
        ids = sorted(positions)
        clearance = fence.clearance_m(np.array([positions[v][:2] for v in ids], dtype=float))
        worst = int(np.argmin(clearance))
        if clearance[worst] < 0.0:
            return f"vehicle {ids[worst]} would be {-clearance[worst]:.1f} m out"
    return "a target in force is outside it"


def describe(fence: Fence | None) -> str:
    """A short operator's line: ``2 zones, margin 1 m`` or ``no fence``."""
    s = fence_summary(fence)
    return "no fence" if not s["zones"] else f"{s['zones']} zones, margin {s['margin_m']:g} m"


class FenceWatcher:
    """Watches the vehicle's PX4 geofence plan (see the module doc). ``daemon``: the
    :class:`companion.daemon.Daemon` whose link, config, view, route and fence in force are
    read; the fence in force changes only through the command, as for every member."""

    def __init__(self, daemon: Any) -> None:
        self.daemon = daemon
        self.cfg = daemon.cfg
        self._lock = threading.Lock()
        self._fence_id: int | None = None  # the newest heard (MAVSDK's thread writes it)
        self._handled: int | None = None  # the one last looked at
        self._handle: object | None = None
        self._task: asyncio.Task[None] | None = None
        self._commander: Any = None
        self.published = self.refused = self.not_leading = 0

    # ---- lifecycle ---------------------------------------------------------------------
    def attach(self) -> None:
        """Start hearing MISSION_CURRENT (before the setup's download, so an upload during the
        take-off is not missed: the first ``fence_id`` heard is compared by content)."""
        from .mavsdk_compat import subscribe_message

        def on_message(message: Any, _user: object) -> None:
            fence_id = fence_id_of(message.fields_json)
            if fence_id is not None:
                with self._lock:
                    self._fence_id = fence_id

        self._handle = subscribe_message(self.daemon.link.direct, "MISSION_CURRENT", on_message)

    def start(self) -> None:
        self._task = asyncio.create_task(self._run())
        event(log, "fence_watch", vehicle=self.cfg.vehicle_id,
              why="[fence] from_px4: a geofence uploaded to the leader's PX4 in flight becomes "
                  "the formation's, through a fence command")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        if self._handle is not None and self.daemon.link is not None:
            from .mavsdk_compat import unsubscribe_message

            unsubscribe_message(self.daemon.link.direct, self._handle)
            self._handle = None
        if self._commander is not None:
            from .px4mission import close_commander

            commander, self._commander = self._commander, None
            await asyncio.to_thread(close_commander, commander)
        event(log, "fence_watch_summary", published=self.published, refused=self.refused,
              not_leading=self.not_leading)

    @property
    def fence_id(self) -> int | None:
        with self._lock:
            return self._fence_id

    # ---- the loop ------------------------------------------------------------------------
    async def _run(self) -> None:
        # Every live member is heard within staleness_s: no member leads before it could have
        # heard a lower id.
        await asyncio.sleep(self.cfg.control.staleness_s)
        while True:
            await asyncio.sleep(LOOK_EVERY_S)
            fence_id = self.fence_id
            if fence_id is None or fence_id == self._handled:
                continue
            self._handled = fence_id
            try:
                await self.changed(fence_id)
            except Exception as exc:  # noqa: BLE001  a watcher's bug never stops the flight
                event(log, "fence_watch_failed", logging.ERROR,
                      why=f"{type(exc).__name__}: {exc}"[:300])

    def _live_positions(self) -> dict[int, tuple[float, float, float]]:
        """The newest heard position of each live member (own included): a state that arrived
        within ``staleness_s``, as the formation's snapshots count a member."""
        view, cfg = self.daemon.view, self.cfg
        now, fresh_s = self.daemon._now(), cfg.control.staleness_s  # noqa: SLF001
        found = {}
        for v in cfg.members:
            history = view.vehicles.get((cfg.fleet.name, v))
            if history is not None and history.items and \
                    now - history.items[-1].t_meas_s <= fresh_s:
                found[v] = history.items[-1].position_ned_m
        return found

    async def changed(self, fence_id: int) -> None:
        """PX4's geofence plan is ``fence_id`` now: download it and, as the leader, publish it
        unless it is refused or already in force."""
        from mavsdk.plugins.mission_raw import MissionRawError

        from .px4mission import leader_of

        cfg, daemon = self.cfg, self.daemon
        try:
            system = await daemon.link.sdk.first_autopilot(timeout_s=0)
            fence = await asyncio.wait_for(download_px4_fence(
                system, cfg.fleet.origin, cfg.fence.margin_m), DOWNLOAD_TIMEOUT_S)
        except FenceRefused as exc:
            await self._refuse(fence_id, str(exc))
            return
        except (MissionRawError, TimeoutError) as exc:
            event(log, "fence_download_failed", logging.WARNING, fence_id=fence_id,
                  why=str(exc) or type(exc).__name__, next=f"tried again in {RETRY_S:g} s")
            await asyncio.sleep(RETRY_S)
            self._handled = None  # looked at again
            return
        if fence is None:  # cleared: the fleet file's, as at setup
            fence = cfg.fence.to_fence()
        if fence == daemon.fence:
            event(log, "fence_already_flown", fence_id=fence_id, fence=describe(fence),
                  why="PX4's plan is the fence in force")
            return
        positions = self._live_positions()
        leader = leader_of(cfg.members, cfg.vehicle_id, set(positions))
        if leader != cfg.vehicle_id:
            self.not_leading += 1
            event(log, "fence_not_taken", logging.WARNING, fence_id=fence_id, leader=leader,
                  why="a fence uploaded to a member that does not lead: the formation flies "
                      "one fence, its leader's", next=f"upload it to vehicle {leader}")
            self._tell(MAV_SEVERITY_WARNING, f"Fence not taken: upload to vehicle {leader}")
            return
        problems = leader_problems(fence, {f"vehicle {v}'s position": p
                                           for v, p in sorted(positions.items())}, daemon.route)
        if problems:
            await self._refuse(fence_id, problems[0] + (
                f" ({len(problems) - 1} more problems)" if len(problems) > 1 else ""),
                short_reason(fence, positions))
            return
        await self._publish(fence_id, fence)

    async def _refuse(self, fence_id: int, why: str, short: str | None = None) -> None:
        """Said in the log in full, to the ground station in ``short`` (a STATUSTEXT holds 50
        characters)."""
        self.refused += 1
        event(log, "fence_refused", logging.WARNING, source="px4", fence_id=fence_id, why=why,
              kept="the fence in force", next="upload a corrected fence")
        self._tell(MAV_SEVERITY_WARNING, f"Fence refused: {short or why}")

    async def _publish(self, fence_id: int, fence: Fence | None) -> None:
        cfg = self.cfg
        try:
            from .px4mission import open_commander

            if self._commander is None:
                self._commander = await asyncio.to_thread(open_commander, cfg)
            command, answers = await asyncio.to_thread(_send_fence, self._commander,
                                                       cfg.formation, fence_to_flat(fence))
        except Exception as exc:  # noqa: BLE001  (Zenoh's errors): said, nothing sent
            event(log, "fence_not_published", logging.ERROR, fence_id=fence_id,
                  why=f"{type(exc).__name__}: {exc}"[:300])
            self._tell(MAV_SEVERITY_WARNING, "Fence not taken: the bus refused it")
            return
        self.published += 1
        refused = [a.line() for a in answers if not a.accepted]
        event(log, "fence_published", fence_id=fence_id, seq=command.seq, fence=describe(fence),
              accepted=[a.vehicle for a in answers if a.accepted],
              answers=[a.line() for a in answers],
              why="the leader's PX4 geofence, sent as the formation's fence command")
        if refused:
            self._tell(MAV_SEVERITY_WARNING, f"Fence refused: {refused[0]}")
        else:
            self._tell(MAV_SEVERITY_INFO, f"Fence: {describe(fence)}, {len(answers)} took it")

    def _tell(self, severity: int, text: str) -> None:
        if self.daemon.gcs is not None:
            self.daemon.gcs.tell(severity, text)


def _send_fence(commander: Any, formation: str, flat: tuple[float, ...]) -> tuple[Any, list[Any]]:
    """Wait to hear the formation's members, send the fence command, collect the answers."""
    from .commands import addressed
    from .mission_cli import wait_to_hear

    members = addressed([formation], commander.fleet_formations)
    wait_to_hear(commander, members, HEAR_S)
    command = commander.send("fence", [formation], lead_s=LEAD_S, fence=flat)
    return command, commander.answers(command, ANSWER_S, members)
