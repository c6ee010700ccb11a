"""The daemon's safety rules, tick by tick, against a fake vehicle link and a fake bus."""

from __future__ import annotations

import asyncio
import logging
import time
from pathlib import Path

import numpy as np
from msgspec.structs import replace

from companion.bus import Keys
from companion.config import load_config
from companion.daemon import Daemon, TrackingLag
from companion.link import FrameMap, OwnState
from companion.logs import RateLimited
from companion.schema import SCHEMA_VERSION, DecisionMsg, ObstacleTrack, VehicleState

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"


class FakeLink:
    def __init__(self) -> None:
        self.own: OwnState | None = None
        self.sent: list[np.ndarray] = []  # the accelerations
        self.trajectory: list[tuple[np.ndarray, np.ndarray]] = []  # their positions, velocities
        self.stops = 0
        self.starts = 0
        self.mode = "OFFBOARD"
        self.armed = True

    async def set_setpoint(self, position_ned_m: np.ndarray, velocity_ned_mps: np.ndarray,
                           accel_ned_mps2: np.ndarray) -> None:
        self.sent.append(np.array(accel_ned_mps2))
        self.trajectory.append((np.array(position_ned_m), np.array(velocity_ned_mps)))

    async def stop_offboard(self) -> None:
        self.stops += 1

    async def start_offboard(self, attempts: int = 1) -> None:
        self.starts += 1


class FakeBus:
    def __init__(self, fleet: str) -> None:
        self.keys = Keys(fleet)
        self.put_log: list[tuple[str, object]] = []
        self.bad = RateLimited(logging.getLogger("test.bus"), "bus_bad_payload")

    def put(self, key: str, payload: object) -> None:
        self.put_log.append((key, payload))


def daemon() -> tuple[Daemon, FakeLink, FakeBus]:
    d = Daemon(load_config(EXAMPLE, 0))
    link, bus = FakeLink(), FakeBus(d.cfg.fleet.name)
    d.link, d.bus = link, bus  # type: ignore[assignment]
    d.frame = FrameMap(np.zeros(3))
    d.streaming, d.phase, d.t0_s = True, "flying", time.time() - 1.0
    return d, link, bus


def obstacle_wall(d: Daemon) -> None:
    """A wall of obstacles right ahead, closing: nothing in A_u leaves every cone in one tick."""
    now = time.time()
    for k, (e, dn) in enumerate([(e, dn) for e in (-6.0, 0.0, 6.0) for dn in (-6.0, 0.0, 6.0)]):
        d.view.add_obstacle(ObstacleTrack(SCHEMA_VERSION, f"w{k}", now, (12.0, e, -10.0 + dn),
                                          (-2.0, 0.0, 0.0), 4.0, "test"), now)


def fresh(link: FakeLink, velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    link.own = OwnState(time.time(), np.array([0.0, 0.0, -10.0]), np.array(velocity))


async def test_no_own_telemetry_stops_streaming_then_resumes() -> None:
    d, link, bus = daemon()
    fresh(link)
    link.own = OwnState(time.time() - 2.0, link.own.position_ned_m, link.own.velocity_ned_mps)
    await d._tick()
    assert link.stops == 1 and not d.streaming and d.telemetry_lost
    assert not link.sent  # nothing streamed on stale data: PX4's offboard-loss failsafe acts
    await d._tick()
    assert link.stops == 1  # said once, not every tick
    fresh(link)
    await d._tick()
    assert not d.telemetry_lost
    await asyncio.sleep(0)  # the offboard restart task runs
    assert link.starts == 1 and d.streaming
    await d._tick()
    assert len(link.sent) == 1  # streaming the decision again


async def test_every_tick_streams_the_decision_and_publishes_state_and_decision() -> None:
    d, link, bus = daemon()
    fresh(link, (2.0, 0.0, 0.0))
    await d._tick()
    assert len(link.sent) == 1
    kinds = [type(p) for _, p in bus.put_log]
    assert VehicleState in kinds and DecisionMsg in kinds
    decision = next(p for _, p in bus.put_log if isinstance(p, DecisionMsg))
    np.testing.assert_allclose(decision.accel_ned_mps2, link.sent[0])
    assert decision.latency_s >= 0.0 and decision.compute_s > 0.0


async def test_the_setpoint_is_the_planned_motion_half_a_period_ahead_in_the_local_frame(
        monkeypatch) -> None:
    """The first setpoint starts the reference from the measured state, extrapolated by the
    vehicle's tracking lag (where it will be when it gets there)."""
    d, link, _ = daemon()
    d.frame = FrameMap(np.array([100.0, -20.0, 1.5]))  # fleet = local + offset
    now = time.time()
    monkeypatch.setattr("companion.daemon.time.time", lambda: now)
    link.own = OwnState(now, np.array([3.0, 4.0, -10.0]), np.array([2.0, -1.0, 0.5]))
    lag = 0.4
    d.tracking_lag = TrackingLag(lag, d.cfg.period_s)
    await d._tick()
    (pos, vel), a = link.trajectory[0], link.sent[0]
    h = 0.5 * d.cfg.period_s
    np.testing.assert_allclose(vel, [2.0, -1.0, 0.5] + a * h)
    ahead = lag + h
    np.testing.assert_allclose(pos, [3.0 + 2.0 * ahead, 4.0 - ahead, -10.0 + 0.5 * ahead]
                               + 0.5 * a * h * h)


async def test_the_reference_leads_a_lagging_vehicle_and_restarts_when_it_is_left_behind(
        monkeypatch) -> None:
    """A vehicle that lags its setpoints (PX4: ~0.4 s) is driven by the reference, which
    integrates the decided accelerations; one left farther behind than the bounds pulls the
    reference back onto them, said and counted."""
    d, link, _ = daemon()
    d.frame = FrameMap(np.zeros(3))
    clock = [time.time()]
    monkeypatch.setattr("companion.daemon.time.time", lambda: clock[0])
    link.own = OwnState(clock[0], np.array([0.0, 0.0, -10.0]), np.zeros(3))
    await d._tick()
    ref_p, ref_v = (np.array(x) for x in d._reference)
    clock[0] += d.cfg.period_s  # the vehicle has not moved yet (own state unchanged)
    link.own = OwnState(clock[0], np.array([0.0, 0.0, -10.0]), np.zeros(3))
    await d._tick()
    (pos, vel), a, h = link.trajectory[1], link.sent[1], 0.5 * d.cfg.period_s
    np.testing.assert_allclose(vel, ref_v + a * h)
    np.testing.assert_allclose(pos, ref_p + ref_v * h + 0.5 * a * h * h)
    assert d.reference_resets.count == 0
    clock[0] += d.cfg.period_s  # now the vehicle is 5 m away from the reference: pulled
    link.own = OwnState(clock[0], np.array([5.0, 0.0, -10.0]), np.zeros(3))
    await d._tick()
    assert d.reference_resets.count == 1
    (pos, vel), a = link.trajectory[2], link.sent[2]
    planned = pos - vel * h + 0.5 * a * h * h  # the planned state the setpoint was made from
    assert abs(np.linalg.norm(planned - [5.0, 0.0, -10.0]) - d.cfg.control.reference_reset_m) < 0.05


def test_the_tracking_lag_is_measured_as_the_references_lead_along_the_velocity() -> None:
    lag = TrackingLag(None, period_s=0.05)
    assert lag.lag_s == 0.0
    vel = np.array([5.0, 0.0, 0.0])
    told = [lag.observe(np.array([2.0, 0.3, 0.0]), vel) for _ in range(200)]  # 2 m ahead at 5
    assert abs(lag.lag_s - 0.4) < 0.01 and 1 <= sum(told) <= 5
    lag.observe(np.array([50.0, 0.0, 0.0]), vel)  # one wild sample moves it a little, bounded
    assert lag.lag_s < 0.45
    before = lag.lag_s
    lag.observe(np.array([2.0, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]))  # too slow to tell
    assert lag.lag_s == before
    fixed = TrackingLag(0.25, period_s=0.05)
    fixed.observe(np.array([2.0, 0.0, 0.0]), vel)
    assert fixed.lag_s == 0.25


def test_a_setpoint_flown_too_long_brakes_where_an_acceleration_flies_on() -> None:
    """An overloaded companion's vehicle flies its last setpoint for as long as it comes late
    (MAVSDK repeats it). Against the emulator's PX4 controller, held 2 s: the trajectory
    setpoint keeps the speed within what it planned and then brakes; the acceleration alone
    (what was streamed before) ran away to well above ``v_max``."""
    from sim.emulator.dynamics import Body, Controller, Limits, Setpoint, step
    from sim.emulator.params import Params

    d, _, _ = daemon()
    pos, vel, a = np.array([0.0, 0.0, -10.0]), np.array([5.0, 0.0, 0.0]), np.array([0.0, 4.0, 0.0])
    p_sp, v_sp, a_ff = d._trajectory(pos, vel, a)
    limits, dt_s = Limits.from_params(Params()), 0.004

    def held(sp: Setpoint) -> tuple[float, float]:
        body, ctl = Body(list(pos), list(vel), [0.0, 0.0, 0.0], on_ground=False, ground_d_m=0.0), Controller()
        speeds = []
        for _ in range(int(2.0 / dt_s)):
            step(body, ctl, sp, limits, dt_s)
            speeds.append(float(np.linalg.norm(body.vel_ned_mps)))
        return max(speeds), speeds[-1]

    top, last = held(Setpoint(tuple(p_sp), tuple(v_sp), tuple(a_ff)))
    assert top <= np.linalg.norm(v_sp) + 0.5 and last < 1.0, (top, last)
    top_acc, _ = held(Setpoint(acc_ned_mps2=tuple(a_ff)))
    assert top_acc > 8.0, top_acc  # 9.2 m/s: 5 m/s plus 2 s of 4 m/s^2 across


async def test_no_feasible_acceleration_flies_the_least_bad_one_flagged() -> None:
    d, link, bus = daemon()
    fresh(link, (8.0, 0.0, 0.0))
    obstacle_wall(d)
    await d._tick()
    decision = next(p for _, p in bus.put_log if isinstance(p, DecisionMsg))
    assert not decision.feasible and decision.candidates_feasible == 0
    assert len(link.sent) == 1  # still commands something: the latest collision, braking
    assert link.sent[0][0] < 0.0


class FakeBad:
    def __init__(self) -> None:
        self.whys: list[str] = []

    def hit(self, **fields: object) -> None:
        self.whys.append(str(fields["why"]))


async def test_refused_input_is_counted_by_reason_and_echoes_are_not() -> None:
    d, link, bus = daemon()
    bus.bad = FakeBad()  # type: ignore[attr-defined]
    now = time.time()
    own = VehicleState(SCHEMA_VERSION, 0, now, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                       (0.0, 0.0, 0.0), 0, "OFFBOARD", True, 0, "flying")
    d._on_state(bus.keys.state(0), own)
    d._on_state(bus.keys.state(0), own)  # the bus echoing our own state: a duplicate
    d._on_state(bus.keys.state(1), replace(own, id=1, index=1, t_meas_s=now + 60.0))
    d._on_obstacle(bus.keys.obstacle("o"), ObstacleTrack(SCHEMA_VERSION, "o", now, (0.0, 0.0, 0.0),
                                                         (0.0, 0.0, 0.0), -1.0, "test"))
    assert bus.bad.whys == ["refused: measured in the future (clock skew or forged)",  # type: ignore[attr-defined]
                            "refused: radius not positive"]
    assert d.view.refused == 2


async def test_infeasible_ticks_are_counted_and_logged_rate_limited(caplog) -> None:
    d, link, bus = daemon()
    obstacle_wall(d)
    with caplog.at_level("WARNING", logger="companion.daemon"):
        for _ in range(3):
            fresh(link, (8.0, 0.0, 0.0))
            await d._tick()
    assert d.infeasible.count == 3
    assert [r.getMessage() for r in caplog.records].count("infeasible") == 1


async def test_own_liveliness_token_is_no_neighbour(caplog) -> None:
    d, link, bus = daemon()
    with caplog.at_level("INFO", logger="companion.daemon"):
        d._on_alive(str(d.cfg.vehicle_id), True)
        d._on_alive("3", True)
    joined = [r for r in caplog.records if r.getMessage() == "neighbour_joined"]
    assert [r.fields["neighbour"] for r in joined] == ["3"]  # type: ignore[attr-defined]


async def test_a_landing_still_under_way_at_shutdown_is_cancelled_and_awaited() -> None:
    d, link, bus = daemon()
    landing = asyncio.Event()

    async def land() -> None:
        landing.set()
        await asyncio.sleep(60.0)

    link.land = land  # type: ignore[attr-defined]
    d.cfg = replace(d.cfg, mission=replace(d.cfg.mission, on_arrival="land"))
    d._advance_phase(time.time(), np.asarray(d.cfg.target, dtype=float), np.zeros(3))
    await asyncio.wait_for(landing.wait(), 1.0)
    assert d.phase == "landing" and d._land_task is not None
    d.link, d.bus = None, None  # only the landing task is left to shut down
    await asyncio.wait_for(d._shutdown(), 1.0)
    assert d._land_task.cancelled()


async def test_a_process_frozen_in_the_middle_of_a_tick_says_it_stalled(caplog,
                                                                        monkeypatch) -> None:
    """SIGSTOP can land inside a tick, not only between ticks: the control loop's next wake-up
    is then on time and cannot tell; the tick itself does."""
    d, link, bus = daemon()
    fresh(link, (2.0, 0.0, 0.0))
    clock = [time.time()]
    monkeypatch.setattr("companion.daemon.time.time", lambda: clock[0])

    async def frozen(position_ned_m: np.ndarray, velocity_ned_mps: np.ndarray,
                     accel_ned_mps2: np.ndarray) -> None:  # the process stops for 3 s here
        link.sent.append(np.array(accel_ned_mps2))
        clock[0] += 3.0

    with caplog.at_level("ERROR"):
        await d._tick()
        assert not [r for r in caplog.records if r.getMessage() == "stalled"]  # a normal tick
        link.set_setpoint = frozen  # type: ignore[method-assign]
        link.own = OwnState(clock[0], link.own.position_ned_m, link.own.velocity_ned_mps)
        await d._tick()
    assert [r.getMessage() for r in caplog.records] == ["stalled"]


def test_a_basis_change_is_told_at_once_and_flapping_once_a_second(caplog, monkeypatch) -> None:
    """An overloaded process flips between formation and individual every other tick: one
    line per second says so (with the count), not one per flip; a settled change is told at
    once, and the last of a flapping run is told within the second."""
    d, _, _ = daemon()
    clock = [100.0]
    monkeypatch.setattr("companion.daemon.time.monotonic", lambda: clock[0])
    with caplog.at_level("INFO", logger="companion.daemon"):
        d._note_basis("formation", [])
        for k in range(40):  # 2 s of ticks, flapping
            clock[0] += 0.05
            d._note_basis("individual" if k % 2 == 0 else "formation", [3] if k % 2 == 0 else [])
        clock[0] += 0.05
        d._note_basis("individual", [3])  # settles here
        for _ in range(25):
            clock[0] += 0.05
            d._note_basis("individual", [3])
    told = [r.fields for r in caplog.records if r.getMessage() == "decision_basis"]  # type: ignore[attr-defined]
    assert told[0]["basis"] == "formation" and told[0]["changes"] == 1
    assert 2 <= len(told) <= 4  # not 42
    assert told[-1]["basis"] == "individual" and told[-1]["missing"] == [3]
    assert sum(t["changes"] for t in told) == 42, told
