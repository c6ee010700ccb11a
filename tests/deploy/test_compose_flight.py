"""The compose fleet flies a whole mission in containers, as a user would run it.

Builds the image (``docker/build.sh``: on a base made from Debian packages where no registry
answers), starts ``docker/compose.yaml`` with ``SCENARIO=short_keeping`` (the 25 s scenario;
``docker compose up`` defaults to paper_keeping, 50 s, through the same file), waits for
mission control to judge the flight, watches the hovering fleet with the README's monitor
command, then ``down`` while a monitor records the bus and ``docker events`` logs every exit.

Needs a Docker engine: ``docker/engine.sh`` uses a running one or, as root, starts Debian's
dockerd (and stops it at the end). Where none can run the tests fail and say why; they never
skip. The first run on a machine makes the base (~45 s) and the image (~40 s); later runs
reuse them from the engine's data root. Fixed host ports (the fleet file's): TCP 7447, UDP
14540-14544 and 14580-14584 must be free.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager as ContextManager
from pathlib import Path
from typing import Any

import pytest

from companion.monitor.record import read_recording
from companion.schema import VehicleState

ROOT = Path(__file__).resolve().parents[2]
ENGINE, BUILD, COMPOSE, INPUTS = (str(ROOT / "docker" / n)
                                  for n in ("engine.sh", "build.sh", "compose.sh", "inputs.sh"))
SCENARIO = "short_keeping"
FLEET_FILE = f"config/fleet/compose_{SCENARIO}.toml"
IDS = [0, 1, 2, 3, 4]
SERVICES = ["router", "emulator", *(f"companion-{i}" for i in IDS), "mission"]
PROJECT = "formation-companion-test"
COMPANION = str(Path(sys.executable).parent / "companion")
MISSION_TIMEOUT_S = 240  # ready (~20 s) + 25 s of flight + judging, with room for a loaded machine

pytestmark = pytest.mark.timeout(1500)


def _run(argv: list[str], env: dict[str, str], timeout_s: float,
         what: str) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(argv, env=env, cwd=ROOT, capture_output=True, text=True,
                            timeout=timeout_s)
    if result.returncode != 0:
        pytest.fail(f"{what} failed (exit {result.returncode}):\n{result.stdout[-3000:]}\n"
                    f"{result.stderr[-3000:]}")
    return result


def _busy_ports() -> list[str]:
    """Ports another process holds. TCP binds as the router's listener does, with
    SO_REUSEADDR: a previous run's connections linger in TIME_WAIT for a minute, which the
    router's bind ignores, while a listening socket still makes the bind fail."""
    busy = []
    for kind, ports in ((socket.SOCK_STREAM, [7447]),
                        (socket.SOCK_DGRAM, [*range(14540, 14545), *range(14580, 14585)])):
        for port in ports:
            with socket.socket(socket.AF_INET, kind) as s:
                if kind == socket.SOCK_STREAM:
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    busy.append(f"{'tcp' if kind == socket.SOCK_STREAM else 'udp'}/{port}")
    return busy


def _container(env: dict[str, str], service: str) -> dict[str, Any]:
    cid = _run([COMPOSE, "ps", "-q", service], env, 60, f"compose ps {service}").stdout.strip()
    assert cid, f"no container for {service}"
    out = _run(["docker", "inspect", cid], env, 60, f"docker inspect {service}").stdout
    return json.loads(out)[0]


def _save_logs(env: dict[str, str], path: Path) -> None:
    logs = subprocess.run([COMPOSE, "logs", "--no-color"], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    path.write_text(logs.stdout + logs.stderr)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory,
           sitl_ports: Callable[[], ContextManager[None]]) -> Iterator[dict[str, Any]]:
    """Engine, image, ``up -d``, and mission control's verdict; always ``down`` at the end.
    From the port check to ``down`` it holds the SITL's fixed ports (the host network's
    14540+i / 14580+i), which real PX4 SITL's tests fly on too (tests/conftest.py)."""
    tmp = tmp_path_factory.mktemp("compose")
    ports = contextlib.ExitStack()
    start = subprocess.run([ENGINE, "start"], capture_output=True, text=True, timeout=900)
    if start.returncode != 0:
        pytest.fail("no container engine can run here, so the compose fleet cannot be "
                    f"tested: {start.stderr.strip()}")
    host = start.stdout.strip().rpartition("export DOCKER_HOST=")[2]
    started_engine = "started dockerd" in start.stderr
    env = {**os.environ, "DOCKER_HOST": host, "COMPOSE_PROJECT_NAME": PROJECT,
           "SCENARIO": SCENARIO, "OUT_DIR": str(tmp / "out")}
    state: dict[str, Any] = {"env": env, "tmp": tmp, "out": tmp / "out" / SCENARIO, "up": False}
    try:
        timings = {}
        # The tree under test, as it is when its image is built (docker/build.sh labels it).
        state["inputs"] = _run([INPUTS], env, 60, "docker/inputs.sh").stdout.strip()
        t = time.monotonic()
        _run([BUILD], env, 1200, "docker/build.sh")
        timings["build_s"] = time.monotonic() - t
        ports.enter_context(sitl_ports())
        busy = _busy_ports()
        if busy:
            pytest.fail(f"the compose fleet's host ports are taken: {busy} (another fleet "
                        "running? docker/compose.sh down)")
        t = time.monotonic()
        state["up"] = True
        _run([COMPOSE, "up", "-d", "--no-build"], env, 300, "compose up")
        mission = _container(env, "mission")["Id"]
        try:
            waited = subprocess.run(["docker", "wait", mission], env=env, capture_output=True,
                                    text=True, timeout=MISSION_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"mission control did not finish within {MISSION_TIMEOUT_S} s "
                        f"(the containers' logs: {tmp / 'compose.log'})")
        timings["flight_s"] = time.monotonic() - t
        state["mission_exit"] = int(waited.stdout.strip())
        _save_logs(env, tmp / "flight.log")  # the flight's, whatever the later tests do
        state["timings"] = timings
        (tmp / "timings.json").write_text(json.dumps(timings))
        yield state
    finally:
        if state["up"]:
            _save_logs(env, tmp / "compose.log")
            subprocess.run([COMPOSE, "down", "--timeout", "15"], env=env, cwd=ROOT,
                           capture_output=True, timeout=300)
        ports.close()
        if started_engine:
            subprocess.run([ENGINE, "stop"], capture_output=True, timeout=120)


def test_mission_flies_the_scenario(flight: dict[str, Any]) -> None:
    out: Path = flight["out"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == SCENARIO
    assert summary["collisions"] == 0, summary["collisions"]
    paths = {vid: (v["arrived"], round(v["path_length_m"], 1))
             for vid, v in summary["vehicles"].items()}
    assert summary["all_arrived"] is True, \
        f"(arrived, path m) per vehicle: {paths}; logs: {flight['tmp'] / 'flight.log'}"
    assert sorted(int(i) for i in summary["vehicles"]) == IDS
    assert all(v["arrived"] for v in summary["vehicles"].values())
    assert summary["min_obstacle_clearance_m"] > 0.0
    assert flight["mission_exit"] == 0, \
        f"mission control exited {flight['mission_exit']} (logs: {flight['tmp'] / 'flight.log'})"
    rec = read_recording(out / "flight.mcap")
    assert rec.complete
    heard = {m.record.id for m in rec.messages if isinstance(m.record, VehicleState)}
    assert heard == set(IDS)
    assert any(m.topic == f"fleet/{SCENARIO}/mission" for m in rec.messages)


def test_monitor_lists_every_vehicle(flight: dict[str, Any]) -> None:
    """The README's command, from the host, against the running stack (vehicles holding)."""
    result = _run([COMPANION, "monitor", "--config", FLEET_FILE, "--once", "--json",
                   "--wait-s", "3"], flight["env"], 60, "companion monitor")
    snap = json.loads(result.stdout)
    assert snap["fleet"] == SCENARIO
    vehicles = {v["id"]: v for v in snap["vehicles"]}
    assert sorted(vehicles) == IDS
    for v in vehicles.values():
        assert v["link"]["alive"] is True and v["link"]["health"] == "ok", v["link"]
        assert v["status"] == "arrived", v["status"]
        assert v["distance_to_target_m"] < 2.0


def test_one_image_every_service_up_no_restarts(flight: dict[str, Any]) -> None:
    containers = {s: _container(flight["env"], s) for s in SERVICES}
    assert len({c["Image"] for c in containers.values()}) == 1
    for service, c in containers.items():
        assert c["RestartCount"] == 0, f"{service} restarted {c['RestartCount']} times"
        assert c["State"]["Running"] is (service != "mission"), (service, c["State"])
        assert c["HostConfig"]["NetworkMode"] == "host" and c["HostConfig"]["Init"] is True


def test_image_is_the_tree_under_test_and_companions_load_its_kernels(
        flight: dict[str, Any]) -> None:
    """The image flown was built from this tree (the hash of its inputs, docker/inputs.sh,
    which docker/build.sh labels it with), and every companion loaded the kernels the image
    warmed rather than compiling them (five compiling at once took ~17 s each)."""
    env = flight["env"]
    image = _container(env, "companion-0")["Image"]
    labels = json.loads(_run(["docker", "image", "inspect", image], env, 60,
                             "docker image inspect").stdout)[0]["Config"]["Labels"] or {}
    assert labels.get("formation-companion.inputs") == flight["inputs"], \
        f"the image flown was not built from the tree under test: {labels}"
    ready_s = {}
    for i in IDS:
        cid = _container(env, f"companion-{i}")["Id"]
        logs = _run(["docker", "logs", cid], env, 60, f"docker logs companion-{i}")
        started = [json.loads(line) for line in (logs.stdout + logs.stderr).splitlines()
                   if '"event": "started"' in line]
        assert len(started) == 1, started
        assert started[0]["kernels_compiled"] == 0, started[0]
        ready_s[i] = started[0]["kernels_ready_s"]
    (flight["tmp"] / "kernels_ready_s.json").write_text(json.dumps(ready_s))


def test_down_stops_companions_first_and_everything_exits_0(flight: dict[str, Any]) -> None:
    env, tmp = flight["env"], flight["tmp"]
    recording = tmp / "down.mcap"
    monitor = subprocess.Popen([COMPANION, "monitor", "--config", FLEET_FILE, "--no-table",
                                "--record", str(recording)], cwd=ROOT, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    events = subprocess.Popen(["docker", "events", "--filter", "event=die", "--filter",
                               f"label=com.docker.compose.project={PROJECT}",
                               "--format", "{{json .}}"], env=env, stdout=subprocess.PIPE,
                              text=True)
    try:
        time.sleep(3.0)  # the monitor joins the bus and hears every vehicle
        _run([COMPOSE, "down", "--timeout", "15"], env, 300, "compose down")
        flight["up"] = False
        time.sleep(1.0)
    finally:
        events.terminate()
        died_lines = events.communicate(timeout=30)[0].splitlines()
        monitor.send_signal(signal.SIGINT)
        monitor.wait(timeout=30)
    died = {}
    for line in died_lines:
        e = json.loads(line)
        died[e["Actor"]["Attributes"]["com.docker.compose.service"]] = (
            int(e["Actor"]["Attributes"]["exitCode"]), e["timeNano"])
    running = set(SERVICES) - {"mission"}
    assert set(died) == running, died
    assert {s: code for s, (code, _) in died.items()} == {s: 0 for s in running}
    last_companion_ns = max(died[f"companion-{i}"][1] for i in IDS)
    assert last_companion_ns < died["emulator"][1] and last_companion_ns < died["router"][1]
    # Each companion stopped offboard and said so on the bus before it exited.
    last: dict[int, VehicleState] = {}
    for m in read_recording(recording).messages:
        if isinstance(m.record, VehicleState):
            last[m.record.id] = m.record
    assert sorted(last) == IDS
    assert {i: s.status for i, s in last.items()} == {i: "stopped" for i in IDS}
    assert _run([COMPOSE, "ps", "-q"], env, 60, "compose ps").stdout.strip() == ""
