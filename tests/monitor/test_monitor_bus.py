"""The monitor on a real Zenoh bus (loopback, free ports, multicast off) against fake fleets:
discovery of vehicles already flying, of every fleet (no --fleet) and a fleet lost, stale/gone,
garbage, recording (clean stop and SIGKILL), replay. The fake fleets are separate processes so
they can be frozen and killed."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from companion.bus import zenoh_config
from companion.config import ZenohSettings
from companion.monitor.discovery import BusSource
from companion.monitor.model import FleetModel
from companion.monitor.record import Recorder, read_recording
from companion.schema import SCHEMA_VERSION, VehicleState, encode
from sim.ports import free_tcp_port

from .conftest import Processes, monitor_once_json
from .mcap_check import check_recording

pytestmark = pytest.mark.timeout(60)

ROW_FIELDS = {"fleet", "id", "formation", "status", "last_status", "mode", "armed",
              "position_ned_m", "speed_mps", "target_ned_m",
              "distance_to_target_m", "nearest_obstacle", "nearest_neighbour", "decision",
              "age_s", "clock", "link", "alarms", "fence"}


async def until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        await asyncio.sleep(0.05)


def page_snapshot(url: str, ready, timeout_s: float = 10.0) -> dict:
    """The monitor page's snapshot once ``ready(snapshot)`` holds."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            snap = json.loads(urllib.request.urlopen(url, timeout=1).read())
            if snap and ready(snap):
                return snap
        except OSError:
            pass
        assert time.monotonic() < deadline, f"{url} never showed what was expected"
        time.sleep(0.2)


def health(model: FleetModel, vid: int) -> str:
    key = (model.fleet, vid)
    return model.health(model.vehicles[key], time.time()) if key in model.vehicles else "absent"


def test_a_late_monitor_in_client_mode_lists_every_vehicle_with_every_field(procs, fleet, router):
    procs.fake_fleet(fleet, "--mode", "client", "--connect", router, "--vehicles", "3")
    time.sleep(1.0)  # the fleet is flying before the monitor starts
    snap = monitor_once_json(fleet, "--mode", "client", "--connect", router)
    rows = {v["id"]: v for v in snap["vehicles"]}
    assert sorted(rows) == [0, 1, 2, 3]
    for v in rows.values():
        assert set(v) == ROW_FIELDS
        assert v["link"]["health"] == "ok" and v["link"]["alive"] is True
        assert v["link"]["rate_hz"] > 10 and v["age_s"] < 0.5
        assert v["nearest_obstacle"]["id"] == "crosser" and v["nearest_neighbour"] is not None
        assert set(v["decision"]) >= {"feasible", "group", "part", "compute_ms"}
        assert v["position_ned_m"] and v["mode"] == "OFFBOARD" and v["armed"] is True
        assert v["fence"] is None  # this fleet has none
    assert rows[2]["alarms"] == ["infeasible"] and not rows[1]["alarms"]
    assert snap["mission"]["time_s"] > 1.0 and snap["obstacles"][0]["radius_m"] == 6.0
    assert snap["errors"]["total"] == 0
    # One unnamed formation on its fleet-file route (its length unknown without --config),
    # closing at the fleet's 5 m/s north (the gap is north but for 1.5 m of height).
    (formation,) = snap["formations"]
    assert (formation["name"], formation["members"], formation["command"]) == ("", [0, 1, 2, 3], None)
    assert {k: formation["waypoint"][k] for k in ("i", "n", "agree")} == {"i": 1, "n": None, "agree": True}
    eta = formation["eta"]
    assert abs(eta["closing_mps"] - 5.0) < 0.01 and eta["s"] > 0
    assert abs(eta["s"] - eta["distance_m"] / eta["closing_mps"]) < 0.1


def test_peer_mode_on_one_machine(procs, fleet):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs.fake_fleet(fleet, "--mode", "peer", "--listen", endpoint, "--vehicles", "5,6")
    snap = monitor_once_json(fleet, "--mode", "peer", "--connect", endpoint)
    assert [v["id"] for v in snap["vehicles"]] == [5, 6]
    assert all(v["link"]["health"] == "ok" for v in snap["vehicles"])


async def test_a_frozen_vehicle_turns_stale_then_gone_when_killed_and_stays_listed(
        procs: Processes, fleet: str, router: str):
    frozen = procs.fake_fleet(fleet, "--mode", "client", "--connect", router, "--vehicles", "3")
    killed = procs.fake_fleet(fleet, "--mode", "client", "--connect", router, "--vehicles", "4")
    model = FleetModel(fleet, stale_after_s=0.5)
    source = BusSource(model, ZenohSettings(mode="client", connect=[router], insecure=True),
                       asyncio.get_running_loop())
    try:
        await until(lambda: all(health(model, v) == "ok" for v in range(5)), 5.0, "all ok")
        frozen.send_signal(signal.SIGSTOP)  # data stops, the token stays (lease 10 s)
        await until(lambda: health(model, 3) == "stale", 2.0, "vehicle 3 stale")
        assert model.vehicles[(fleet, 3)].alive is True
        frozen.kill()  # its session dies with it: the token vanishes at once
        t_kill = time.monotonic()
        await until(lambda: health(model, 3) == "gone", 2.0, "vehicle 3 gone")
        killed.kill()
        await until(lambda: health(model, 4) == "gone", 2.0, "vehicle 4 gone")
        assert time.monotonic() - t_kill < 2.5
        snap = model.snapshot(time.time())
        rows = {v["id"]: v for v in snap["vehicles"]}
        assert sorted(rows) == [0, 1, 2, 3, 4]  # gone, not dropped
        assert "gone" in rows[3]["alarms"] and rows[3]["position_ned_m"] is not None
        assert health(model, 0) == "ok"
    finally:
        source.close()


def test_without_a_fleet_the_monitor_lists_every_fleet_with_formations_and_one_lost(
        procs: Processes, fleet: str, router: str, tmp_path: Path):
    """Fleet ``<fleet>`` (the router: 0, 1, 2, unnamed formation) and fleet ``<fleet>b`` in two
    processes, formations ``left`` (0, 1) and ``right`` (2): the same ids as the first fleet.
    No --fleet: both fleets, every vehicle with its formation; --fleet narrows to one. Killed,
    fleet b is lost (every token gone) and stays listed, on a monitor that was watching (its
    page's snapshot; a monitor started afterwards never hears of fleet b); the recording of the
    airspace keeps every vehicle's fleet (its topic) and formation (its states)."""
    other = f"{fleet}b"
    left = procs.fake_fleet(other, "--mode", "client", "--connect", router, "--vehicles", "0,1",
                            "--formation", "left", "--east-m", "100")
    right = procs.fake_fleet(other, "--mode", "client", "--connect", router, "--vehicles", "2",
                             "--formation", "right", "--east-m", "100")
    path = tmp_path / "airspace.mcap"
    page = f"http://127.0.0.1:{free_tcp_port()}/api/snapshot"
    watcher = procs.spawn([sys.executable, "-m", "companion.cli", "monitor", "--insecure",
                           "--mode", "client", "--connect", router, "--no-table", "--record", str(path),
                           "--web", page.split("/")[2]],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    snap = monitor_once_json(None, "--mode", "client", "--connect", router)
    listed = {(v["fleet"], v["id"]): (v["formation"], v["link"]["health"]) for v in snap["vehicles"]}
    assert listed == {(fleet, 0): ("", "ok"), (fleet, 1): ("", "ok"), (fleet, 2): ("", "ok"),
                      (other, 0): ("left", "ok"), (other, 1): ("left", "ok"),
                      (other, 2): ("right", "ok")}
    assert snap["fleet"] is None and [(f["name"], f["vehicles"], f["formations"], f["health"])
                                      for f in snap["fleets"]] == [
        (fleet, 3, [""], "live"), (other, 3, ["left", "right"], "live")]
    assert snap["obstacles"][0]["fleet"] == fleet and snap["errors"]["total"] == 0
    narrowed = monitor_once_json(other, "--mode", "client", "--connect", router)
    assert [(v["fleet"], v["id"], v["formation"]) for v in narrowed["vehicles"]] == [
        (other, 0, "left"), (other, 1, "left"), (other, 2, "right")]
    assert [f["name"] for f in narrowed["fleets"]] == [other] and narrowed["obstacles"] == []

    assert [f["health"] for f in page_snapshot(page, lambda s: len(s["fleets"]) == 2)["fleets"]] \
        == ["live", "live"]
    left.kill()
    right.kill()  # every token of fleet b vanishes with its sessions
    lost = page_snapshot(page, lambda s: s["fleets"][1]["health"] == "lost")
    assert [(f["name"], f["health"], f["gone"]) for f in lost["fleets"]] == [
        (fleet, "live", 0), (other, "lost", 3)]
    assert {v["id"]: (v["status"], v["formation"]) for v in lost["vehicles"]
            if v["fleet"] == other} == {0: ("gone", "left"), 1: ("gone", "left"), 2: ("gone", "right")}
    assert all(v["link"]["health"] == "ok" for v in lost["vehicles"] if v["fleet"] == fleet)
    watcher.send_signal(signal.SIGINT)
    _, err = watcher.communicate(timeout=10)
    assert watcher.returncode == 0, err
    formations = {(m.topic, m.record.formation) for m in read_recording(path).messages
                  if isinstance(m.record, VehicleState)}
    assert formations == {(f"fleet/{fleet}/vehicles/{v}/state", "") for v in (0, 1, 2)} | {
        (f"fleet/{other}/vehicles/{v}/state", f) for v, f in ((0, "left"), (1, "left"), (2, "right"))}


def _wait_listening(monitor: subprocess.Popen[str], timeout_s: float = 30.0) -> None:
    """Until the monitor says it is subscribed (its first stderr line after start-up)."""
    assert monitor.stderr is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = monitor.stderr.readline()
        if line.startswith("monitor: listening"):
            return
        if not line and monitor.poll() is not None:
            raise AssertionError(f"the monitor exited ({monitor.returncode}) before listening")
    raise AssertionError(f"the monitor did not say it listens within {timeout_s} s")


def _matched_publisher(session: zenoh.Session, key: str, timeout_s: float = 10.0) -> zenoh.Publisher:
    """A publisher on ``key`` once the router routes it to a subscriber (the monitor: nothing
    else here subscribes). Why: the monitor's "listening" means it declared its subscriber,
    and on a loaded machine the router may learn of it after a put that follows at once."""
    publisher = session.declare_publisher(key)
    deadline = time.monotonic() + timeout_s
    while not publisher.matching_status.matching:
        if time.monotonic() > deadline:
            raise AssertionError(f"no subscriber of {key} within {timeout_s} s")
        time.sleep(0.02)
    return publisher


def test_garbage_on_the_bus_is_counted_and_shown_never_a_crash(procs, fleet, router):
    monitor = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "monitor", "--insecure", "--fleet", fleet, "--mode", "client",
         "--connect", router, "--once", "--json", "--wait-s", "2.5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs.children.append(monitor)
    session = zenoh.open(zenoh_config(ZenohSettings(mode="client", connect=[router], insecure=True)))
    try:
        _wait_listening(monitor)
        bad_state = encode(VehicleState(SCHEMA_VERSION, 9, time.time(), (float("nan"), 0.0, 0.0),
                                        (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 9, "X", False, 0, "flying"))
        wrong_type = encode(VehicleState(SCHEMA_VERSION, 1, time.time(), (0.0,) * 3, (0.0,) * 3,
                                         (0.0,) * 3, (0.0,) * 3, 1, "X", False, 0, "flying"))
        sent = [("vehicles/1/state", b"\x00\xff garbage")] * 3 + [
            ("vehicles/9/state", bad_state), ("vehicles/1/decision", wrong_type), ("mission", b"")]
        publishers = {key: _matched_publisher(session, f"fleet/{fleet}/{key}") for key, _ in sent}
        for key, payload in sent:
            publishers[key].put(payload)
        out, err = monitor.communicate(timeout=20)
    finally:
        session.close()
    assert monitor.returncode == 0, err
    snap = json.loads(out)
    errors = snap["errors"]
    assert errors["total"] == 6
    assert errors["by_key"][f"fleet/{fleet}/vehicles/1/state"] == {"undecodable": 3}
    assert errors["by_key"][f"fleet/{fleet}/vehicles/9/state"] == {"non-finite number": 1}
    assert errors["by_key"][f"fleet/{fleet}/vehicles/1/decision"] == {"wrong payload for key": 1}
    assert errors["by_key"][f"fleet/{fleet}/mission"] == {"undecodable": 1}
    assert sorted(v["id"] for v in snap["vehicles"]) == [0, 1, 2]  # the fleet is still shown


def _record(fleet: str, router: str, path: Path, procs: Processes) -> subprocess.Popen[str]:
    return procs.spawn([sys.executable, "-m", "companion.cli", "monitor", "--insecure", "--fleet", fleet,
                        "--mode", "client", "--connect", router, "--no-table",
                        "--record", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_record_stops_cleanly_on_ctrl_c_into_an_mcap_with_json_schemas(procs, fleet, router, tmp_path):
    path = tmp_path / "flight.mcap"
    recorder = _record(fleet, router, path, procs)
    _wait_listening(recorder)
    time.sleep(2.5)
    recorder.send_signal(signal.SIGINT)
    _, err = recorder.communicate(timeout=10)
    assert recorder.returncode == 0, err
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()  # only a cleanly finished file has one
        assert summary is not None and summary.statistics.message_count > 200
        assert {s.name: s.encoding for s in summary.schemas.values()} == {
            "VehicleState": "jsonschema", "DecisionMsg": "jsonschema",
            "ObstacleTrack": "jsonschema", "MissionGo": "jsonschema", "Liveliness": "jsonschema"}
        topics = {c.topic for c in summary.channels.values()}
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        assert topics == {f"fleet/{fleet}/{k}" for k in (
            "vehicles/0/state", "vehicles/1/state", "vehicles/2/state", "vehicles/0/decision",
            "vehicles/1/decision", "vehicles/2/decision", "obstacles/crosser", "mission",
            "alive/0", "alive/1", "alive/2")}
        for _schema, _channel, message in reader.iter_messages(topics=[f"fleet/{fleet}/vehicles/0/state"]):
            state = json.loads(message.data)
            assert message.publish_time == int(state["t_meas_s"] * 1e9)  # measurement time
            assert 0 <= message.log_time - message.publish_time < 0.5e9  # receive time, after it
    assert read_recording(path).complete
    seen = check_recording(path)  # independent readers, Foxglove's schema rules
    assert seen["messages"] == summary.statistics.message_count and set(seen["topics"]) == topics


def test_a_killed_recorder_leaves_every_whole_chunk_readable(procs, fleet, router, tmp_path):
    """SIGKILL: no index, no footer; the recorder closes a chunk every second, so everything
    received until at most ~1 s before the kill is still there."""
    path = tmp_path / "killed.mcap"
    recorder = _record(fleet, router, path, procs)
    _wait_listening(recorder)
    time.sleep(3.5)
    recorder.kill()
    recorder.wait()
    rec = read_recording(path)
    assert not rec.complete
    states = [m for m in rec.messages if isinstance(m.record, VehicleState)]
    span_s = states[-1].recv_s - states[0].recv_s
    assert span_s >= 1.5, span_s  # >= 3.5 s minus startup (~1 s) minus the open chunk (<= 1 s)
    # Its report says so instead of judging the cut-off flight as a whole one.
    report = subprocess.run([sys.executable, "-m", "sim.cli", "report", str(path), "--out",
                             str(tmp_path / "report")], capture_output=True, text=True, timeout=60)
    assert "recording truncated" in report.stderr, report.stderr
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert any("recording truncated" in f for f in summary["faults"])


async def test_replay_puts_a_recording_back_on_the_bus_with_its_vehicles_coming_and_going(
        procs: Processes, fleet: str, router: str, tmp_path: Path):
    path = tmp_path / "flight.mcap"
    session = zenoh.open(zenoh_config(ZenohSettings(mode="client", connect=[router], insecure=True)))
    recorder = Recorder(path, fleet).attach(session)
    time.sleep(2.0)
    recorder.close()
    session.close()
    replayed = f"{fleet}r"
    model = FleetModel(replayed)
    source = BusSource(model, ZenohSettings(mode="client", connect=[router], insecure=True),
                       asyncio.get_running_loop())
    try:
        replay = procs.spawn([sys.executable, "-m", "sim.cli", "replay", str(path), "--insecure",
                              "--fleet", replayed, "--mode", "client", "--connect", router, "--speed", "2",
                              "--wait-s", "0.5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        await until(lambda: [health(model, v) for v in range(3)] == ["ok"] * 3
                    and replayed in model.t0_s and (replayed, "crosser") in model.obstacles,
                    5.0, "replayed")
        await until(lambda: replay.poll() is not None, 10.0, "replay end")
        assert replay.returncode == 0, replay.stderr.read()
        assert "nothing subscribes" not in replay.stderr.read()  # the monitor was there
        await until(lambda: all(health(model, v) == "gone" for v in range(3)), 2.0, "gone")
        heard = sum(v.messages for v in model.vehicles.values())
        recorded = sum(isinstance(m.record, VehicleState) or type(m.record).__name__ == "DecisionMsg"
                       for m in read_recording(path).messages)
        assert heard == recorded
    finally:
        source.close()
