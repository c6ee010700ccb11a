"""The per-airframe companion daemon: one asyncio process per vehicle.

Phases: connect -> health -> take off -> offboard -> *positioning* (fly to ``start``, alone)
-> *ready* (hover there) -> mission go on the bus -> *flying* (the formation consensus, see
:mod:`companion.fleetview`) -> *arrived* (hold the slot, still avoiding) or *landing*.

Every tick (wall-clock slots, so all members tick in the same slot): newest own telemetry in,
decision, trajectory setpoint out, own state and decision published. Safety rules:

- no own telemetry for ``telemetry_timeout_s``: stop streaming setpoints (PX4's offboard-loss
  failsafe or Hold takes over), status ``failsafe``; resume when telemetry returns;
- no feasible acceleration: the core's least-bad choice, published with ``feasible=false``;
- a member missing from the snapshot: individual avoidance this tick, never no avoidance;
- offboard refused or lost: retried with doubling backoff, each attempt logged;
- the bus lost (no router, or no peer): logged at once (``bus_lost``, ``bus_restored``);
  avoidance goes on with what was last heard (silent vehicles and obstacles are predicted
  with a growing radius until ``forget_s``);
- the daemon itself stalled (frozen, starved) longer than ``telemetry_timeout_s``: logged
  (``stalled``); the queued telemetry it finds is older than what it has used, so it is
  dropped, and the stale-telemetry rule above applies until fresh samples arrive.
"""

from __future__ import annotations

import asyncio
import contextvars
import functools
import json
import logging
import math
import signal
import time
from collections.abc import Callable
from dataclasses import replace

import msgspec
import numpy as np
from mavsdk.asyncio import MavsdkError

from . import kernels, mavsdk_compat
from .avoidance import Decision, Fence, Planner, Spheres, confirm
from .bus import Bus
from .buslink import DAEMON_POLL_S, BusLink
from .commands import RETASKS, CommandBook
from .config import CompanionConfig, avoidance_params
from .fleetview import Added, FleetView, PlanRow, as_obstacles
from .gcsreport import GcsReport
from .geofence import FenceRefused, download_px4_fence, fence_from_flat, fence_refusal
from .keys import Keys, fleet_of
from .link import FrameMap, LinkError, VehicleLink
from .logs import RateLimited, event, num
from .plans import Combinations, decide_shared, own_row, plan_lead_s
from .reference import ReferenceLaw, TrackingLag
from .routes import FormationRoute, retarget, route_problems
from .schema import (
    SCHEMA_VERSION,
    CommandAck,
    DecisionMsg,
    MissionCommand,
    MissionGo,
    ObstacleTrack,
    Payload,
    Status,
    VehicleState,
)
from .traffic import AdsbFeed
from .vehicleclock import ClockWatch, clock_refusal

log = logging.getLogger("companion.daemon")
#: Offboard retry backoff bounds, seconds.
RETRY_FIRST_S, RETRY_MAX_S = 0.5, 8.0
#: A mode other than OFFBOARD for this long while we stream means offboard was lost.
OFFBOARD_LOST_S = 1.5
#: Positioning is done when this near the start and this slow.
READY_SPEED_MPS = 1.0
#: SYSTEM_TIME's interval while the setup measures the clock (PX4's default: 1 s).
SYSTEM_TIME_SETUP_US = 100_000
#: A mission go for further ahead than this is refused (a mistaken or hostile clock).
MAX_GO_AHEAD_S = 60.0
#: Phases that fly the formation's consensus (a holding formation still decides together).
FORMATION_PHASES = ("flying", "arrived", "holding")
#: A decision basis that keeps changing is told at most this often (see ``_note_basis``).
BASIS_TOLD_EVERY_S = 1.0


def speed_limit_advice(limit_mps: float | None, v_max_mps: float) -> str | None:
    """What to tell the user when PX4's MPC_XY_VEL_MAX (None: unread) is below ``v_max``:
    PX4 caps the velocity of the trajectory setpoints there, so the vehicle flies slower than
    the planner assumes. Advice only: flying slower is no reason not to fly."""
    if limit_mps is None or limit_mps >= v_max_mps:
        return None
    return (f"PX4 caps the setpoints' speed across at {limit_mps:g} m/s, below v_max "
            f"{v_max_mps:g}: the vehicle flies slower than planned; set MPC_XY_VEL_MAX >= "
            f"{v_max_mps:g} on the vehicle (PX4 allows up to 20)")


#: Longest wait for PX4's geofence plan at setup (MAVSDK retries each message itself).
FENCE_DOWNLOAD_TIMEOUT_S = 10.0


class Daemon:
    def __init__(self, config: CompanionConfig, combinations: Combinations | None = None,
                 views: dict[bytes, FleetView] | None = None) -> None:
        """``combinations``, ``views``: shared with the other daemons of this process (see
        :class:`companion.plans.Combinations`, :func:`view_key`); None: this daemon's own."""
        self.cfg = config
        self.combinations = combinations
        self.planner = Planner(avoidance_params(config))
        c = config.control
        views, key = {} if views is None else views, view_key(config)
        if key not in views:
            views[key] = FleetView(config.members, config.vehicle_id, config.period_s,
                                   c.snapshot_lag_s, c.staleness_s, c.history_s, c.forget_s,
                                   config.limits.accel_max, config.fleet.name, config.formation,
                                   len(self.planner.accels), config.limits.v_max)
        self.view = views[key]
        self.view.deciders.add(config.vehicle_id)
        #: Shared plan rows: each member evaluates its own row this far ahead (0: none shared,
        #: every member evaluates the whole formation's rows itself).
        self.plan_lead_s = plan_lead_s(c.snapshot_lag_s, config.period_s)
        self._plan: tuple[float, PlanRow] | None = None
        #: The acceleration last streamed: what the vehicle flies between telemetry and tick.
        self._last_accel = np.zeros(3)
        #: The reference the setpoints fly (fleet frame): position and velocity at the next
        #: tick, as planned; None until the first setpoint, and after any stop of streaming.
        self._reference: tuple[np.ndarray, np.ndarray] | None = None
        self.reference_resets = RateLimited(log, "reference_reset")
        self.tracking_lag = TrackingLag(config.control.tracking_lag_s, config.period_s)
        self.reference_law = ReferenceLaw(config.period_s, config.limits.v_max,
                                          c.reference_reset_m, c.reference_reset_mps)
        self.fleets_heard: set[str] = {config.fleet.name}
        #: ADS-B traffic from PX4 (``[adsb]``), once the frame is known.
        self.adsb: AdsbFeed | None = None
        #: The host clock against the vehicle's GPS time, and threats told to the ground
        #: station (docs/clocks-and-gcs.md); both once the link is up.
        self.clock: ClockWatch | None = None
        self.gcs: GcsReport | None = None
        #: What the daemon's time is behind the host's: 0 (``[clock] time_base = "host"``), or
        #: the measured host - GPS offset (``"gps"``): every stamp, tick and age is on it.
        self.time_offset_s = 0.0
        self.phase: Status = "starting"
        self.t0_s: float | None = None
        self.frame: FrameMap | None = None
        self.link: VehicleLink | None = None
        self.bus: Bus | None = None
        self.buslink: BusLink | None = None
        self._owns_bus = False
        self.streaming = False
        self.telemetry_lost = False
        self._basis = ""
        self._basis_told_s = -math.inf
        self._basis_changes = 0
        self._basis_fields: dict[str, object] = {}
        self._not_offboard_since_s: float | None = None
        self._retry_at_s = 0.0
        self._retry_backoff_s = RETRY_FIRST_S
        self._retry_task: asyncio.Task[None] | None = None
        self._land_task: asyncio.Task[None] | None = None
        self.overruns = RateLimited(log, "tick_overrun")
        self.infeasible = RateLimited(log, "infeasible")
        self.not_member = RateLimited(log, "formation_mismatch")
        #: Operator commands (``companion mission``): sequence numbers seen, the pending one.
        self.commands = CommandBook(config.vehicle_id, config.formation, config.fleet_formations,
                                    config.target, config.limits.min_altitude_m,
                                    config.limits.max_altitude_m)
        #: Where a ``hold`` keeps the vehicle (fleet frame): the stopping point at the switch,
        #: as PX4's Hold brakes and holds where it stops; None unless holding.
        self._hold_at: tuple[float, float, float] | None = None
        #: An ``abort`` stopped offboard: never restarted by this daemon (PX4 holds).
        self._aborted = False
        #: The formation's route and the progress along it (:mod:`companion.routes`), and a
        #: planner per leg speed (``v_max`` at the waypoint's ``speed_mps``).
        self.route = FormationRoute.from_config(config)
        self.commands.retask_problems = self.route.problems
        self.commands.fence_problems = self.fence_problems
        self._planners: dict[float | None, Planner] = {None: self.planner}
        if len(self.route.route.waypoints) > 1:  # a one-leg route's target is the config's
            self._route_changed()
        #: ``[mission] source = "px4"``: reads the PX4's mission while this vehicle leads its
        #: formation, and publishes it as the route (:mod:`companion.px4mission`).
        self.px4_mission = None
        #: ``[fence] from_px4``: watches the PX4's geofence plan in flight; the leader publishes
        #: a new one as the formation's fence command (:mod:`companion.fencewatch`).
        self.fence_watch = None

    # ---- bus input (runs on the loop, never blocks) -------------------------------------
    def _on_state(self, key: str, payload: Payload) -> None:
        """A state of any fleet: kept (members to fly with, every other vehicle to avoid).
        Checked and told (a fleet heard, a formation mismatch) once per view: a sample a
        daemon sharing this view took before is skipped."""
        if payload is self.view.taken:
            return
        fleet = fleet_of(key)
        if not (isinstance(payload, VehicleState) and fleet is not None
                and key == _keys(fleet).state(payload.id)):
            self.bus.bad.hit(key=key, why="payload does not match its key")
            return
        if fleet not in self.fleets_heard:
            self.fleets_heard.add(fleet)
            event(log, "fleet_heard", fleet=fleet, why="a fleet admitted by [fleet] admit: its "
                  "vehicles are avoided (reciprocally), never flown with, whatever their ids")
        elif fleet == self.cfg.fleet.name and payload.id != self.cfg.vehicle_id:
            expected = self.cfg.fleet_formations.get(payload.id)
            if payload.formation != expected:
                self.not_member.hit(vehicle=payload.id, formation=payload.formation,
                                    expected=expected, why="a vehicle of our fleet names a "
                                    "formation the fleet file does not give it (or is not in "
                                    "the fleet file): avoided, not flown with")
        self._count_refused(key, self.view.add_state(payload, self._now(), fleet))

    def _on_obstacle(self, key: str, payload: Payload) -> None:
        """An obstacle track of any fleet's tracker: every tracked obstacle is avoided."""
        if payload is self.view.taken:
            return
        fleet = fleet_of(key)
        if isinstance(payload, ObstacleTrack) and fleet is not None \
                and key == _keys(fleet).obstacle(payload.id):
            self._count_refused(key, self.view.add_obstacle(payload, self._now(), fleet))
        else:
            self.bus.bad.hit(key=key, why="payload does not match its key")

    def _count_refused(self, key: str, added: Added) -> None:
        if added.refused:
            detail = f": {self.view.refused_why}" if added is Added.IMPLAUSIBLE else ""
            self.bus.bad.hit(key=key, why=f"refused: {added.value}{detail}")

    def _on_mission(self, key: str, payload: Payload) -> None:
        """The first go fixes the mission's clock; its repeats are welcome, any other go is
        refused and counted (only mission control may send one: the bus's access control)."""
        if not isinstance(payload, MissionGo) or payload.t0_s == self.t0_s:
            return
        if self.t0_s is not None:
            self.bus.bad.hit(key=key, why=f"refused: a second mission go (t0 {num(payload.t0_s, 3)}, "
                                          f"the mission's is {num(self.t0_s, 3)})")
        elif payload.t0_s > self._now() + MAX_GO_AHEAD_S:
            self.bus.bad.hit(key=key, why=f"refused: a mission go more than {MAX_GO_AHEAD_S} s ahead")
        else:
            self.t0_s = payload.t0_s
            event(log, "mission_go_received", t0_s=payload.t0_s)

    def _on_command(self, key: str, payload: Payload) -> None:
        """An operator command (only the mission role may put one: the access control):
        answered at once on this vehicle's ack key, accepted or refused with the reason;
        an accepted one acts at the first tick at or after its effective time."""
        if not isinstance(payload, MissionCommand):
            self.bus.bad.hit(key=key, why="payload does not match its key")
            return
        if not self.commands.is_for_me(payload):
            return
        now = self._now()
        ok, why = self.commands.receive(payload, self.phase, self.t0_s is not None, now)
        if ok and payload.action == "go":
            self.t0_s = payload.t_effective_s
            event(log, "mission_go_received", t0_s=payload.t_effective_s, seq=payload.seq)
        event(log, "command_accepted" if ok else "command_refused",
              logging.INFO if ok else logging.WARNING, seq=payload.seq, action=payload.action,
              t_effective_s=round(payload.t_effective_s, 3), why=why)
        self.bus.put(self.bus.keys.ack(self.cfg.vehicle_id), CommandAck(
            SCHEMA_VERSION, self.cfg.vehicle_id, payload.seq, payload.action, ok, why, now,
            self.phase))

    async def _apply_command(self, slot_s: float, pos: np.ndarray, vel: np.ndarray) -> None:
        """Act on the pending command whose effective time has come (at this tick)."""
        command = self.commands.due(slot_s)
        if command is None:
            return
        action, phase = command.action, self.phase
        if action == "hold" and phase in ("flying", "arrived"):
            # Not the position at the switch: a vehicle at speed can only reach that by
            # braking past it and flying back, so a hold would swing through it.
            brake = np.asarray(self.cfg.limits.accel_max, dtype=float)
            self._hold_at = _vec(pos + vel * np.abs(vel) / (2.0 * brake))
            self._set_phase("holding", f"command {command.seq}: hold here, still avoiding")
        elif action == "resume" and phase == "holding":
            self._hold_at = None
            self._set_phase("flying", f"command {command.seq}: resume the targets")
        elif action in RETASKS and phase not in ("landing", "aborted", "stopped"):
            route = self.route.apply(command)
            self._route_changed()
            event(log, "route_set", seq=command.seq, action=action,
                  waypoints=len(route.waypoints), target=list(self.cfg.target))
            if phase == "holding":
                self._hold_at = None
                self._set_phase("flying", f"command {command.seq}: {action}")
        elif action == "land" and phase not in ("landing", "stopped"):
            self._hold_at = None
            self._set_phase("landing", f"command {command.seq}: land")
            self._land_task = asyncio.create_task(self._land())
        elif action == "abort" and phase != "stopped":
            self._aborted, self._hold_at = True, None
            self._set_phase("aborted", f"command {command.seq}: abort; PX4 Hold, no avoidance")
            if self._land_task is not None and not self._land_task.done():
                self._land_task.cancel()
            self.streaming = False
            try:
                await self.link.stop_offboard()
                if phase == "landing":
                    await self.link.action.hold()
            except Exception as exc:  # noqa: BLE001  (MAVSDK's errors): said, flight goes on
                event(log, "abort_failed", logging.ERROR, why=f"{type(exc).__name__}: {exc}")
        elif action == "fence" and phase not in ("landing", "aborted", "stopped"):
            self._install_fence(fence_from_flat(command.fence), f"command {command.seq}")
        elif (action, phase) not in (("hold", "holding"), ("land", "landing"),
                                     ("abort", "aborted")):
            event(log, "command_not_applied", logging.WARNING, seq=command.seq, action=action,
                  phase=phase, why="the phase changed between the answer and the effective time")

    def _route_changed(self) -> None:
        """The target (the config's: what every phase flies to and arrives at) and the leg's
        planner after the route or its waypoint changed."""
        p = self.route.progress
        self.cfg = msgspec.structs.replace(self.cfg, target=p.target(self.cfg.vehicle_id))
        speed = p.route.speed_mps(p.index)
        if speed not in self._planners:
            base = self._planners[None].params
            self._planners[speed] = Planner(replace(base, v_max_mps=min(speed, base.v_max_mps)))
        self.planner = self._planners[speed]

    def _agreed(self, snap):  # type: ignore[no-untyped-def]
        """The snapshot the formation decides on, with every member's target from the route's
        progress (flying: advanced on this snapshot, or caught up from the members' keys)."""
        if self.phase not in ("flying", "arrived"):
            return snap  # holding: the members' hold points, as published
        p = self.route.progress
        if self.phase == "flying" and (p.merge(self.route.heard(self.view, snap)) | p.observe(
                snap.time_s, snap.ids, snap.state.position_ned_m,
                self.cfg.mission.arrival_radius_m)):
            self._route_changed()
            event(log, "waypoint", index=p.index, of=len(p.route.waypoints),
                  route_id=p.route.route_id, snapshot_t_s=round(snap.time_s, 3),
                  target=list(self.cfg.target))
        return retarget(snap, p)

    def _on_alive(self, vehicle: str, alive: bool) -> None:
        if vehicle == str(self.cfg.vehicle_id):
            return  # our own token
        event(log, "neighbour_joined" if alive else "neighbour_left", neighbour=vehicle,
              why=None if alive else "liveliness token gone; avoided by its last state until stale")

    def _set_phase(self, phase: Status, why: str) -> None:
        if phase != self.phase:
            event(log, "phase", frm=self.phase, to=phase, why=why)
            self.phase = phase

    # ---- lifecycle -----------------------------------------------------------------------
    async def run(self, stop: asyncio.Event, shared: tuple[Bus, BusLink] | None = None) -> int:
        """Fly until ``stop``; 0 on a clean stop, 1 if setup failed. ``shared``: the session
        (and its link watch) of a process flying several vehicles, left open at the end;
        without it the daemon opens its own."""
        cfg = self.cfg
        loop = asyncio.get_running_loop()
        if shared is None:
            self._owns_bus = True
            self.bus = Bus.open_for(cfg, loop)
            self.buslink = BusLink(self.bus.session, log, every_s=DAEMON_POLL_S)
        else:
            self.bus, self.buslink = shared
        keys = self.bus.keys
        self.bus.declare_alive(cfg.vehicle_id)
        for fleet in dict.fromkeys((cfg.fleet.name, *cfg.fleet.admit)):  # nothing else is heard
            self.bus.subscribe(Keys(fleet).all_states, self._on_state)
            self.bus.subscribe(Keys(fleet).all_obstacles, self._on_obstacle)
        self.bus.subscribe(keys.mission, self._on_mission)
        self.bus.subscribe(keys.command, self._on_command)
        self.bus.subscribe_alive(self._on_alive)
        event(log, "started", vehicle=cfg.vehicle_id, fleet=cfg.fleet.name, members=cfg.members,
              mavlink=cfg.mavlink_url, rate_hz=cfg.control.rate_hz,
              kernels_ready_s=round(self.planner.kernels_ready_s, 3),
              kernels_compiled=kernels.compiled())
        setup = asyncio.create_task(self._setup())
        stopper = asyncio.create_task(stop.wait())
        try:
            await asyncio.wait({setup, stopper}, return_when=asyncio.FIRST_COMPLETED)
            if not setup.done():
                setup.cancel()
                event(log, "stopped_during_setup", why="signal")
                return 0
            try:
                setup.result()
            except MavsdkError as exc:  # MAVSDK's own refusal (arm, takeoff, a parameter)
                raise LinkError(f"{type(exc).__name__}: {exc}") from exc
            await self._control(stop)
            return 0
        except LinkError as exc:
            event(log, "setup_failed", logging.ERROR, why=str(exc))
            return 1
        finally:
            stopper.cancel()
            await self._shutdown()

    async def _setup(self) -> None:
        cfg = self.cfg
        timeout_s = cfg.mission.setup_timeout_s
        self._set_phase("starting", "connecting to the vehicle")
        self.link = await VehicleLink.connect(cfg.mavlink_url, timeout_s)
        await self.link.wait_healthy(timeout_s)
        self.frame = await self.link.frame_map(cfg.fleet.origin, timeout_s)
        if cfg.adsb.enabled:
            fleet_ids = sorted(cfg.fleet_formations)
            self.adsb = AdsbFeed(cfg.adsb, cfg.fleet.origin, cfg.control.forget_s,
                                 (fleet_ids.index(cfg.vehicle_id), len(fleet_ids)))
            self.adsb.attach(mavsdk_compat.direct_plugin(self.link.direct))
        event(log, "frame", offset_ned_m=self.frame.offset_ned_m.round(3).tolist(),
              why="vehicle local frame -> fleet frame from one global/local fix")
        await self._setup_fence()
        await self._check_clock()
        limit_mps = await self.link.horizontal_speed_limit()
        if (why := speed_limit_advice(limit_mps, cfg.limits.v_max)) is not None:
            event(log, "px4_speed_limit", logging.WARNING, mpc_xy_vel_max=limit_mps,
                  v_max=cfg.limits.v_max, why=why)
        await self.link.quiet_streams()
        self._set_phase("takeoff", f"climbing to {cfg.mission.takeoff_alt_m} m")
        await self.link.take_off(cfg.mission.takeoff_alt_m, timeout_s)
        await self.link.start_offboard()
        self.streaming = True
        if cfg.mission.source == "px4":
            from .px4mission import Px4MissionWatcher

            self.px4_mission = Px4MissionWatcher(self)
            self.px4_mission.start()
        if self.fence_watch is not None:
            self.fence_watch.start()
        going = self.t0_s is not None or not cfg.mission.wait_for_go
        self._set_phase("flying" if going else "positioning",
                        "mission already under way" if going else "flying to the start point")

    # ---- the geofence (docs/geofence.md) ------------------------------------------------
    async def _setup_fence(self) -> None:
        """The fence at start: with ``[fence] from_px4``, PX4's geofence plan in place of the
        fleet file's (refused, the fleet file's kept, when it is no fence or excludes this
        vehicle); then a fence that excludes this vehicle's own position fails the setup,
        before take-off: the vehicle could only fly to get no farther out."""
        cfg = self.cfg
        if cfg.fence.from_px4:
            from mavsdk.plugins.mission_raw import MissionRawError

            from .fencewatch import FenceWatcher

            self.fence_watch = FenceWatcher(self)
            self.fence_watch.attach()  # hears PX4's fence id from before this download on

            try:
                system = await self.link.sdk.first_autopilot(timeout_s=0)
                fence = await asyncio.wait_for(download_px4_fence(
                    system, cfg.fleet.origin, cfg.fence.margin_m), FENCE_DOWNLOAD_TIMEOUT_S)
            except (FenceRefused, MissionRawError, TimeoutError) as exc:
                event(log, "fence_refused", logging.WARNING, source="px4",
                      why=str(exc) or type(exc).__name__, kept="the fleet file's [fence]")
            else:
                if fence is None:
                    event(log, "fence_px4_empty", why="PX4 holds no geofence plan: the fleet "
                                                      "file's [fence] is flown")
                else:
                    self.take_fence(fence, "px4")
        own = self._own_fleet_state()
        why = fence_refusal(self._planners[None].params.fence,
                            {"the vehicle's own position": None if own is None else own[1]})
        if why is not None:
            raise LinkError(f"the fence excludes this vehicle, it does not take off: {why}; "
                            f"move the vehicle inside the fence or change [fence]")

    @property
    def fence(self) -> Fence | None:
        """The fence in force (None: none)."""
        return self._planners[None].params.fence

    def fence_problem(self, fence: Fence | None) -> str | None:
        """Why ``fence`` may not be flown here (None: it may): it excludes this vehicle's own
        position or a target of the route in force from the current waypoint on."""
        own = self._own_fleet_state()
        why = ("the vehicle's own position is not known yet: the fence cannot be checked"
               if own is None and fence is not None else
               fence_refusal(fence, {"the vehicle's own position": None if own is None else own[1]}))
        if why is None and fence is not None:
            route = self.route
            why = "; ".join(route_problems(route.route, route.floor_m, route.ceiling_m,
                                           first=route.progress.index, fence=fence)) or None
        return why

    def fence_problems(self, command: MissionCommand) -> list[str]:
        """Why a ``fence`` command is refused by this member (empty: accepted): its zones are
        no fence, or the fence excludes this vehicle or a target in force. Said in the log and
        to the ground station; the answer carries it to the sender."""
        try:
            why = self.fence_problem(fence_from_flat(command.fence))
        except ValueError as exc:
            why = str(exc)
        if why is None:
            return []
        event(log, "fence_refused", logging.WARNING, source=f"command {command.seq}", why=why,
              kept="the fence in force")
        if self.gcs is not None:
            self.gcs.tell(4, f"Fence refused: {why}")  # MAV_SEVERITY_WARNING
        return [why]

    def take_fence(self, fence: Fence | None, source: str) -> tuple[bool, str]:
        """Fly ``fence`` (None: none) from now on, unless it excludes this vehicle's own
        position or a target of the route in force: then it is refused with the reason and
        nothing changes. Returns (accepted, why)."""
        why = self.fence_problem(fence)
        if why is not None:
            event(log, "fence_refused", logging.WARNING, source=source, why=why,
                  kept="the fence in force")
            return False, why
        self._install_fence(fence, source)
        return True, "accepted"

    def _install_fence(self, fence: Fence | None, source: str) -> None:
        """Fly ``fence`` from this tick on (checked already: at the take, or when the command
        was answered)."""
        self._planners = {None: Planner(replace(self._planners[None].params, fence=fence))}
        self.planner = self._planners[None]
        self.route.fence = fence
        self._route_changed()
        event(log, "fence", source=source, zones=0 if fence is None else len(
            fence.inclusion) + len(fence.exclusion) + len(fence.inclusion_circles)
            + len(fence.exclusion_circles), why="no stopping path may leave it")

    def _tell_counts(self, tell: Callable[[RateLimited], None]) -> None:
        """``tell`` (poll: when due; flush: now) every count of this daemon, its link and its
        bus, so each count's last line is its exact total. The bus's counts are its session's
        (shared by the daemons of a process, :mod:`companion.pack`): told without a vehicle."""
        for counter in (self.overruns, self.infeasible, self.not_member,
                        *([self.link.dropped] if self.link is not None else []),
                        *(self.adsb.counters.values() if self.adsb is not None else [])):
            tell(counter)
        for counter in self.bus.counters() if self.bus is not None else []:
            contextvars.Context().run(tell, counter)

    async def _shutdown(self) -> None:
        self._tell_counts(RateLimited.flush)
        self.view.deciders.discard(self.cfg.vehicle_id)
        if self._land_task is not None and not self._land_task.done():
            self._land_task.cancel()
            event(log, "land_cancelled", logging.WARNING, why="shutting down while landing")
        if self._land_task is not None:
            await asyncio.gather(self._land_task, return_exceptions=True)
        if self.px4_mission is not None:
            await self.px4_mission.close()
        if self.fence_watch is not None:
            await self.fence_watch.close()
        if self.link is not None:
            if self.streaming:
                event(log, "offboard_stop", why="shutting down; PX4 goes to Hold")
                await self.link.stop_offboard()
                self.streaming = False
            self._set_phase("stopped", "daemon exiting")
            self._publish_state(self._now(), np.zeros(3), 0)
            if self.gcs is not None:
                self.gcs.close()
            if self.clock is not None:
                self.clock.close()
            if self.adsb is not None:
                self.adsb.close()
                event(log, "adsb_summary", **self.adsb.summary())
            await self.link.close()
        if self.bus is not None and self._owns_bus:
            self.bus.close()
        elif self.bus is not None:
            self.bus.leave(self.cfg.vehicle_id, self)

    # ---- the control loop ------------------------------------------------------------------
    async def _control(self, stop: asyncio.Event) -> None:
        period = self.cfg.period_s
        while not stop.is_set():
            now = self._now()
            slot = math.floor(now / period) * period + 0.5 * period  # mid-slot: robust to jitter
            if slot <= now:
                slot += period
            # A plain sleep, and the stop looked at after it (a stop waits at most one period): a
            # wait_for on the stop event made a task and two timers per daemon per tick.
            await asyncio.sleep(slot - now)
            if stop.is_set():
                break
            late_s = self._now() - slot
            if late_s > self.cfg.control.telemetry_timeout_s:
                self._stalled(late_s)
            elif late_s > period:
                self.overruns.hit(late_s=round(late_s, 3))
            self.buslink.poll()
            self._tell_counts(RateLimited.poll)
            self._drain_adsb()
            self._poll_clock()
            await self._tick(slot)

    def _now(self) -> float:
        """The daemon's time: the host's, or the vehicle's GPS time (``[clock] time_base``)."""
        return time.time() - self.time_offset_s

    def _send_direct(self, name: str, fields: dict[str, object]) -> None:
        """One MAVLink message to the vehicle through MAVSDK's ``mavlink_direct`` (queued by
        MAVSDK; returns at once)."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        mavsdk_compat.direct_plugin(self.link.direct).send_message(  # as the link's own streams
            MavlinkMessage(name, 0, 0, self.link.system_id or 1, 1, json.dumps(fields)))

    async def _check_clock(self) -> None:
        """Measure the host clock against the vehicle's GPS time and refuse to fly (before
        take-off, so before offboard) when it is off by more than ``[clock] max_offset_s``;
        start telling the ground station about threats (:mod:`companion.gcsreport`)."""
        cfg = self.cfg
        self.clock = ClockWatch(cfg.clock, self.link.system_id)
        self.clock.attach(mavsdk_compat.direct_plugin(self.link.direct))
        self._system_time_interval(SYSTEM_TIME_SETUP_US)  # the estimate in ~0.3 s, not 3 s
        offset_s = await self.clock.wait_known(self._send_direct)
        self._system_time_interval(0)  # PX4's default again (1 Hz)
        if (why := clock_refusal(offset_s, cfg.clock)) is not None:
            raise LinkError(f"offboard refused: {why}")
        self._poll_clock()
        self.gcs = GcsReport.start(cfg.gcs, mavsdk_compat.direct_plugin(self.link.direct),
                                   self.link.system_id)

    def _system_time_interval(self, interval_us: int) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for SYSTEM_TIME (0: PX4's default rate). Best effort:
        a PX4 that ignores it keeps 1 Hz, and the setup waits the longer for the estimate."""
        fields = {"target_system": self.link.system_id or 1, "target_component": 1,
                  "command": 511, "confirmation": 0, "param1": 2.0, "param2": float(interval_us),
                  "param3": 0.0, "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
        try:
            self._send_direct("COMMAND_LONG", fields)
        except Exception as exc:  # noqa: BLE001  (MAVSDK's errors): said, the setup goes on
            event(log, "system_time_rate_unset", logging.WARNING, why=f"{type(exc).__name__}: {exc}")

    def _poll_clock(self) -> None:
        """Once a tick: TIMESYNC, the offset's log line, and the GPS time base's offset."""
        if self.clock is None:
            return
        self.clock.poll(self._send_direct)
        if self.cfg.clock.time_base == "gps" and self.clock.clock.base_offset_s is not None:
            self.time_offset_s = self.clock.clock.base_offset_s

    def _clock_fields(self) -> tuple[float, bool, str]:
        """``clock_offset_s``, ``clock_known``, ``time_base`` of a published state."""
        offset = self.clock.clock.offset_s if self.clock is not None else None
        return (0.0 if offset is None else offset, offset is not None, self.cfg.clock.time_base)

    def _drain_adsb(self) -> None:
        """The ADS-B reports PX4 forwarded since the last tick: each aircraft into this
        view and onto the bus (:mod:`companion.traffic`), unless the view already holds as
        recent a measurement of it (another vehicle heard it) or refuses it. Nothing queued:
        nothing to do (the rank below serves only the reports; every tick it cost a pass
        over every vehicle heard)."""
        if self.adsb is None or not (self.adsb.queue or self.adsb.dropped):
            return
        own, fleet = self._own_fleet_state(), self.cfg.fleet.name
        now, me, fresh_s = time.time(), self.cfg.vehicle_id, self.cfg.control.staleness_s
        live = sorted({me} | {v for (f, v), h in self.view.vehicles.items() if f == fleet and
                              v in self.cfg.fleet_formations and h.times
                              and now - h.times[-1] <= fresh_s})
        self.adsb.traffic.set_rank(live.index(me), len(live))  # who owns which aircraft

        def newest(ident: str) -> float | None:
            history = self.view.obstacles.get(f"{fleet}/{ident}")
            return history.times[-1] if history is not None and history.times else None

        def publish(track: ObstacleTrack) -> None:
            added = self.view.add_obstacle(track, self._now())
            if added.refused:
                self._count_refused(self.bus.keys.obstacle(track.id), added)
                return
            self.bus.put(self.bus.keys.obstacle(track.id), track)

        self.adsb.drain(None if own is None else _vec(own[1]), newest, publish)

    def _planned_state(self, pos_now: np.ndarray, vel_now: np.ndarray, lag_s: float
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The state this tick decides for (fleet frame): the reference the setpoints fly
        (:meth:`companion.reference.ReferenceLaw.planned_state`); a pull-back is said and
        counted."""
        pos, vel, off = self.reference_law.planned_state(self._reference, pos_now, vel_now, lag_s)
        if off is not None:
            self.reference_resets.hit(off_m=round(off[0], 2), off_mps=round(off[1], 2))
        return pos, vel

    def _trajectory(self, pos_plan: np.ndarray, vel_plan: np.ndarray,
                    accel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The setpoint for ``accel`` decided on the planned state, in the vehicle's local
        frame (:meth:`companion.reference.ReferenceLaw.setpoint`); the reference moves on by
        one period."""
        law = self.reference_law
        self._reference = law.advance(pos_plan, vel_plan, accel)
        assert self.frame is not None  # a tick has own fleet state only once the frame is known
        pos_sp, vel_sp, a = law.setpoint(pos_plan, vel_plan, accel)
        return pos_sp - self.frame.offset_ned_m, vel_sp, a

    def _stalled(self, late_s: float) -> None:
        event(log, "stalled", logging.ERROR, late_s=round(late_s, 3),
              why="this process did not run (frozen or starved); meanwhile MAVSDK re-sent the "
              "last trajectory setpoint, so PX4 flew to its point (or, if MAVSDK stalled too, "
              "went to its offboard-loss failsafe); queued telemetry older than what was used "
              "is dropped")

    def _own_fleet_state(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        own = self.link.own
        if own is None or self.frame is None:  # stopped during setup, before the frame map
            return None
        return (own.t_s - self.time_offset_s, own.position_ned_m + self.frame.offset_ned_m,
                own.velocity_ned_mps)

    async def _tick(self, slot_s: float | None = None) -> None:
        """One control tick, scheduled for ``slot_s`` (default: now). The snapshot it decides
        on, and the one it plans its row for, are the slot's, however late the tick runs: the
        daemons of a process tick one after another, and the last of 16 ran 25 ms and more
        after the slot, where its own wake-up time picked the next slot's snapshot (another
        snapshot than its mates decided on, and its row filed under a slot nobody combined)."""
        tick_start = self._now()
        slot_s = tick_start if slot_s is None else slot_s
        own = self._own_fleet_state()
        if own is None or tick_start - own[0] > self.cfg.control.telemetry_timeout_s:
            await self._telemetry_lost(own)
            return
        if self.telemetry_lost:
            self.telemetry_lost = False
            event(log, "telemetry_back", why="own telemetry fresh again; resuming offboard")
        t_meas, pos, vel = own
        await self._apply_command(slot_s, pos, vel)
        self._advance_phase(tick_start, pos, vel)
        if self.phase in ("landing", "aborted"):
            self._publish_state(t_meas, np.zeros(3), 0)
            return
        self._keep_offboard(tick_start)
        compute_start = time.perf_counter()
        # Decide for now, not for when the telemetry was measured: the vehicle has flown on
        # under the last setpoint meanwhile (tens of ms on a loaded machine, where deciding on
        # the old state makes the greedy choice overshoot and a hover oscillate and grow).
        age_s = min(max(tick_start - t_meas, 0.0), self.cfg.control.telemetry_timeout_s)
        a = self._last_accel
        pos_now, vel_now = pos + vel * age_s + 0.5 * a * age_s * age_s, vel + a * age_s
        lag_s = self.tracking_lag.lag_s if self.streaming else 0.0
        pos_plan, vel_plan = self._planned_state(pos_now, vel_now, lag_s)
        if self.tracking_lag.observe(pos_plan - pos_now, vel_now):
            event(log, "tracking_lag", lag_s=round(self.tracking_lag.lag_s, 2),
                  why="the vehicle trails its setpoints' reference by this much; decisions "
                  "look at the world that much ahead")
        decision, basis, missing, agreed = self._decide(tick_start + lag_s, tick_start + lag_s,
                                                        pos_plan, vel_plan, slot_s)
        compute_s = time.perf_counter() - compute_start
        self._last_accel = np.array(decision.accel_ned_mps2) if self.streaming else np.zeros(3)
        if self.streaming:
            await self.link.set_setpoint(*self._trajectory(pos_plan, vel_plan,
                                                           decision.accel_ned_mps2))
        else:
            self._reference = None
        sent = self._now()
        self._plan_ahead(slot_s)  # after the setpoint: not on the tick's latency path
        self._publish_state(t_meas, decision.accel_ned_mps2, decision.group, pos, vel)
        common, snapshot_t_s, group_size, recomputed = agreed
        self.bus.put(self.bus.keys.decision(self.cfg.vehicle_id), DecisionMsg(
            SCHEMA_VERSION, self.cfg.vehicle_id, sent, _vec(decision.accel_ned_mps2),
            decision.feasible, decision.group, int(decision.part), decision.candidates_feasible,
            decision.formation_broken, basis, tuple(missing), decision.time_to_collision_s,
            compute_s, sent - t_meas, _vec(common), snapshot_t_s, group_size, recomputed))
        if not decision.feasible:
            self.infeasible.hit(why="no sampled acceleration is feasible; flying the least-bad one",
                                ttc_s=decision.time_to_collision_s)
        # Nothing above waits (the setpoint is sent on the loop): a tick this long was frozen
        # or starved in the middle, which the control loop's wake-up, on time for the next
        # slot, cannot see.
        if self.gcs is not None:
            self.gcs.tick(tick_start, pos_now, vel_now, decision.accel_ned_mps2, self.view,
                          self.cfg.limits.d_safe_m, self.cfg.control.forget_s)
        if (took_s := self._now() - tick_start) > self.cfg.control.telemetry_timeout_s:
            self._stalled(took_s)

    async def _telemetry_lost(self, own: tuple[float, np.ndarray, np.ndarray] | None) -> None:
        if not self.telemetry_lost:
            self.telemetry_lost = True
            age = None if own is None else round(self._now() - own[0], 3)
            event(log, "telemetry_lost", logging.ERROR, age_s=age,
                  why="no own telemetry; stop streaming setpoints so PX4 fails over")
        if self.streaming:
            self.streaming = False
            await self.link.stop_offboard()

    def _advance_phase(self, now: float, pos: np.ndarray, vel: np.ndarray) -> None:
        cfg = self.cfg
        if self.phase in ("positioning", "ready") and self.t0_s is not None and now >= self.t0_s:
            self._set_phase("flying", "mission go")
        elif self.phase == "positioning" and cfg.start is not None:
            if (np.linalg.norm(pos - cfg.start) <= cfg.mission.arrival_radius_m
                    and np.linalg.norm(vel) <= READY_SPEED_MPS):
                self._set_phase("ready", "at the start point; waiting for the mission go")
        elif self.phase == "positioning":
            self._set_phase("ready", "no start point; waiting for the mission go here")
        elif self.phase == "flying" and self.route.progress.at_last and np.linalg.norm(
                pos - cfg.target) <= self._arrival_radius_m():
            on = cfg.mission.on_return if self.route.returning else cfg.mission.on_arrival
            key = "on_return" if self.route.returning else "on_arrival"
            if on == "land":
                self._set_phase("landing", f"target reached; {key} = land")
                self._land_task = asyncio.create_task(self._land())
            else:
                self._set_phase("arrived", "target reached; holding the slot, still avoiding")
        elif self.phase == "arrived" and np.linalg.norm(pos - cfg.target) > self._arrival_radius_m():
            # "arrived" says the vehicle is at its target now, not that it once passed it.
            self._set_phase("flying", "outside the arrival radius; flying back to the target")

    def _arrival_radius_m(self) -> float:
        p = self.route.progress
        return p.route.radius_m(p.index, self.cfg.mission.arrival_radius_m)

    async def _land(self) -> None:
        self.streaming = False
        try:
            await self.link.stop_offboard()
            await self.link.land()
        except Exception as exc:  # noqa: BLE001  (MAVSDK's errors): said, and shutdown goes on
            event(log, "land_failed", logging.ERROR, why=f"{type(exc).__name__}: {exc}",
                  next="PX4 stays in Hold or its offboard-loss failsafe")

    def _keep_offboard(self, now: float) -> None:
        """Notice offboard refused or lost and retry it with doubling backoff."""
        mode_ok = self.link.mode == "OFFBOARD"
        if self.streaming and not mode_ok:
            self._not_offboard_since_s = self._not_offboard_since_s or now
            if now - self._not_offboard_since_s > OFFBOARD_LOST_S:
                event(log, "offboard_lost", logging.WARNING, mode=self.link.mode,
                      why="vehicle left offboard while we streamed")
                self.streaming = False
        elif mode_ok:
            self._not_offboard_since_s = None
            self._retry_backoff_s = RETRY_FIRST_S
        if self.streaming or self._aborted or now < self._retry_at_s \
                or (self._retry_task and not self._retry_task.done()):
            return
        self._retry_at_s = now + self._retry_backoff_s
        self._retry_backoff_s = min(2.0 * self._retry_backoff_s, RETRY_MAX_S)
        self._retry_task = asyncio.create_task(self._restart_offboard())

    async def _restart_offboard(self) -> None:
        try:
            await self.link.start_offboard(attempts=1)
            self.streaming = True
            self._not_offboard_since_s = None
        except LinkError as exc:
            event(log, "offboard_retry_failed", logging.WARNING, why=str(exc),
                  next_retry_s=round(self._retry_at_s - time.time(), 2))

    def _decide(self, now: float, t_meas: float, pos: np.ndarray, vel: np.ndarray, slot_s: float
                ) -> tuple[Decision, str, list[int], tuple[np.ndarray, float, int, int]]:
        """The core's decision for this tick, the basis it was taken on, missing members, and
        what the group agreed on: (common acceleration, snapshot time, group size, rows this
        member computed for others)."""
        cfg, view = self.cfg, self.view
        target = np.asarray(self._target(), dtype=float)
        snapshot_t_s = view.snapshot_time(slot_s)
        if not cfg.mission.avoidance:
            d = self.planner.decide(pos, vel, target, Spheres.empty())
            return d, "none", [], (d.accel_ned_mps2, snapshot_t_s, 1, 0)
        d_safe = cfg.limits.d_safe_m
        if self.phase in FORMATION_PHASES:
            snap = view.snapshot(snapshot_t_s)
            if not snap.missing and cfg.vehicle_id in snap.ids:
                snap = self._agreed(snap)
                plan, recomputed = decide_shared(self.planner, view if self.plan_lead_s else None,
                                                 snap, snap.avoid(d_safe), cfg.mission.strategy,
                                                 self.combinations)
                i = snap.ids.index(cfg.vehicle_id)
                fresh = Spheres.concat(view.obstacles_at(now), snap.others_avoided(d_safe))
                self._note_basis("formation", snap.missing)
                # The snapshot is as of T; the own state it is checked against is as of t_meas.
                at_own_time = replace(snap.state, age_s=snap.state.age_s + (t_meas - snap.time_s))
                return (confirm(self.planner, plan[i], at_own_time, i, pos, vel, fresh,
                                cfg.mission.strategy), "formation", [],
                        (plan[i].accel_ned_mps2, snap.time_s, plan[i].group_size, recomputed))
            missing = snap.missing or [cfg.vehicle_id]
        else:
            missing = []
        self._note_basis("individual", missing)
        me = cfg.vehicle_id
        others = as_obstacles(view.neighbours(now, members=False, own_id=me), d_safe)
        d = self.planner.decide(pos, vel, target, Spheres.concat(view.obstacles_at(now), others),
                                view.neighbours(now, own_id=me))
        return d, "individual", missing, (d.accel_ned_mps2, snapshot_t_s, 1, 0)

    def _plan_ahead(self, slot_s: float) -> None:
        """Evaluate the own row of the snapshot one lead ahead; it goes out with the state."""
        self._plan = None
        if self.plan_lead_s <= 0.0 or self.phase not in FORMATION_PHASES \
                or not self.cfg.mission.avoidance:
            return
        snap = self.view.snapshot(self.view.snapshot_time(slot_s + self.plan_lead_s))
        if self.phase in ("flying", "arrived"):
            snap = retarget(snap, self.route.progress)
        row = own_row(self.planner, snap, self.cfg.vehicle_id, snap.avoid(self.cfg.limits.d_safe_m),
                      self.cfg.mission.strategy, self.combinations, self.view.deciders)
        if row is not None:
            self._plan = (snap.time_s, row)

    def _note_basis(self, basis: str, missing: list[int]) -> None:
        """Tell a change of basis; one that flaps (an overloaded process: rows and states
        late every other tick) is told at most every BASIS_TOLD_EVERY_S, with how many
        changes it stands for (a run that ends where it began is told too: it flapped), as a
        log line per flip cost that process more time still."""
        key = f"{basis}:{missing}"
        if key != self._basis:
            why = ("every member's state is in the snapshot" if basis == "formation" else
                   f"members {missing} missing from the snapshot: individual avoidance"
                   if missing else f"phase {self.phase}: flying alone")
            self._basis, self._basis_changes = key, self._basis_changes + 1
            self._basis_fields = {"basis": basis, "missing": missing, "why": why}
        now = time.monotonic()
        if self._basis_changes and now >= self._basis_told_s + BASIS_TOLD_EVERY_S:
            event(log, "decision_basis", **self._basis_fields, changes=self._basis_changes)
            self._basis_told_s, self._basis_changes = now, 0

    def _target(self) -> tuple[float, float, float]:
        if self.phase == "holding" and self._hold_at is not None:
            return self._hold_at
        if self.phase in ("positioning", "ready") and self.cfg.start is not None:
            return self.cfg.start
        if self.phase in ("positioning", "ready") and self.link.own is not None:
            return _vec(self.link.own.position_ned_m + self.frame.offset_ned_m)
        return self.cfg.target

    def _publish_state(self, t_meas: float, accel: np.ndarray, group: int,
                       pos: np.ndarray | None = None, vel: np.ndarray | None = None) -> None:
        if pos is None:
            own = self._own_fleet_state()
            if own is None:
                return
            t_meas, pos, vel = own
        status: Status = "failsafe" if self.telemetry_lost else self.phase
        plan_t_s, row = self._plan if self._plan is not None else (0.0, None)
        state = VehicleState(SCHEMA_VERSION, self.cfg.vehicle_id, t_meas, _vec(pos), _vec(vel),
                             _vec(accel), self._target(), self.cfg.index, self.link.mode,
                             self.link.armed, group, status, self.cfg.formation, plan_t_s,
                             row.packed if row else b"", row.index if row else -1,
                             row.ok if row else False, *self.route.progress.key,
                             *self._clock_fields())
        self.view.add_state(state, self._now())
        self.bus.put(self.bus.keys.state(self.cfg.vehicle_id), state)


@functools.lru_cache(maxsize=64)
def _keys(fleet: str) -> Keys:
    """The keys of ``fleet``, made once: every bus sample's key is checked against them."""
    return Keys(fleet)


def view_key(config: CompanionConfig) -> bytes:
    """Daemons with the same key keep the same fleet view, so the daemons of one process
    (:mod:`companion.pack`) can share one: the view holds what the bus says (every sample
    once, gated once), never a daemon's own decisions, and serves each member its own
    neighbours. Everything the view is built from but the own id: the formation, its
    members and fleet, the timing, the limits the plausibility gate and the plan rows use."""
    return msgspec.json.encode((config.fleet.name, config.formation, config.members,
                                config.period_s, config.control, config.limits))


def _vec(x: np.ndarray) -> tuple[float, float, float]:
    return float(x[0]), float(x[1]), float(x[2])


async def run(config: CompanionConfig) -> int:
    """Run the daemon until SIGINT/SIGTERM/SIGHUP; 0 on a clean stop, 1 if setup failed."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        loop.add_signal_handler(sig, stop.set)
    return await Daemon(config).run(stop)
