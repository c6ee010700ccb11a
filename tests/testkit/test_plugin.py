"""The pytest plugin tested as a plugin: pytest's ``pytester`` writes a throw-away project (an
ini, one test file, no conftest, only the public fixtures) and runs pytest on it in a subprocess
with the installed package, as a user's project would. Each inner run takes 3-8 s."""

from __future__ import annotations

import inspect
import select
import signal
import socket
import textwrap
import time
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]
pytestmark = pytest.mark.timeout(120)


# ---- helpers used by both the inner tests (pasted in by source) and the outer ones ---------
def record(vehicles):
    """Tell the outer test which ports an inner test used."""
    with open("ports.txt", "a") as f:
        f.write(" ".join(str(v.mavlink_port) for v in vehicles) + "\n")


def recorded_ports():
    with open("ports.txt") as f:
        return [[int(p) for p in line.split()] for line in f]


def emulators_alive(ports):
    """Which of these MAVSDK ports still get MAVLink (an emulator sends ATTITUDE at 100 Hz)."""
    socks, alive = {}, set()
    try:
        for port in ports:
            socks[port] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks[port].bind(("127.0.0.1", port))
        deadline = time.monotonic() + 0.5
        while len(alive) < len(socks) and (left := deadline - time.monotonic()) > 0:
            readable, _, _ = select.select([s for p, s in socks.items() if p not in alive], [], [], left)
            alive |= {p for p, s in socks.items() if s in readable}
        return sorted(alive)
    finally:
        for s in socks.values():
            s.close()


async def connect(sdk, vehicle):
    await sdk.add_any_connection(vehicle.mavsdk_url)
    drone = await sdk.first_autopilot(timeout_s=10.0)
    assert drone is not None, "no autopilot on " + vehicle.mavsdk_url
    return drone


HEADER = "\n".join([
    "import select, socket, time",
    "import pytest",
    "from mavsdk.asyncio import ComponentType, Configuration, Mavsdk",
    "from mavsdk.asyncio.plugins.param import ParamAsync",
    "from mavsdk.asyncio.plugins.telemetry import TelemetryAsync",
    "pytestmark = pytest.mark.asyncio",
    "GCS = Configuration.create_with_component_type(ComponentType.GROUND_STATION)",
    *(inspect.getsource(f) for f in (record, recorded_ports, emulators_alive, connect)),
])


def _project(pytester: pytest.Pytester, body: str) -> None:
    """The throw-away project: the ini a user of pytest-asyncio has, and one test file."""
    pytester.makeini("[pytest]\nasyncio_default_fixture_loop_scope = function\n")
    pytester.makepyfile(test_user=HEADER + "\n" + textwrap.dedent(body))


def _run(pytester: pytest.Pytester, *args: str, timeout_s: float = 90) -> pytest.RunResult:
    return pytester.runpytest_subprocess("-p", "no:cacheprovider", *args, timeout=timeout_s)


def _testkit_children(cwd: Path) -> set[str]:
    """Command lines of the sim.testkit child processes working in ``cwd`` (the inner run's
    folder; the leak check must not count another pytest-xdist worker's vehicles)."""
    found = set()
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            argv = cmdline.read_bytes().split(b"\0")
            where = (cmdline.parent / "cwd").resolve()
        except OSError:
            continue
        if any(a.startswith(b"sim.testkit.") for a in argv) and where == cwd.resolve():
            found.add(f"{cmdline.parent.name}: " + b" ".join(argv).decode(errors="replace"))
    return found


# ---- tests ------------------------------------------------------------------------------
def test_vehicles_on_free_ports_answer_mavsdk_with_their_sysid_and_params(pytester: pytest.Pytester) -> None:
    _project(pytester, '''
        async def test_three_vehicles(px4_vehicles):
            vehicles = px4_vehicles(count=3, params={"MIS_TAKEOFF_ALT": 4.0})
            record(vehicles)
            assert [v.sysid for v in vehicles] == [1, 2, 3]
            async with Mavsdk(GCS) as sdk:
                drone = await connect(sdk, vehicles[1])
                assert await drone.get_system_id() == 2
                assert await ParamAsync(drone).get_param_float("MIS_TAKEOFF_ALT") == 4.0
                async for ok in TelemetryAsync(drone).subscribe_health_all_ok():
                    if ok:
                        break
            truth = vehicles[1].truth()
            assert truth.sysid == 2 and truth.landed and not truth.armed

        async def test_the_previous_test_s_vehicles_are_gone_and_two_fleets_coexist(px4_vehicles):
            (previous,) = recorded_ports()
            assert emulators_alive(previous) == []
            first, second = px4_vehicles(), px4_vehicles(count=2)
            assert len({v.mavlink_port for v in first + second}) == 3
            assert [v.sysid for v in second] == [1, 2]
            ports = [v.mavlink_port for v in first + second]
            assert emulators_alive(ports) == sorted(ports)
    ''')
    _run(pytester).assert_outcomes(passed=2)


def test_a_failing_test_still_stops_its_emulator(pytester: pytest.Pytester) -> None:
    _project(pytester, '''
        def test_fails(px4_vehicles):
            vehicles = px4_vehicles(count=2)
            record(vehicles)
            assert emulators_alive([v.mavlink_port for v in vehicles]) == [v.mavlink_port for v in vehicles]
            assert False, "the user's assertion"

        def test_next(px4_vehicles):
            (previous,) = recorded_ports()
            assert emulators_alive(previous) == []
    ''')
    result = _run(pytester)
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*the user's assertion*"])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "sigkill"])
def test_an_interrupted_run_leaves_no_process(pytester: pytest.Pytester, sig: signal.Signals) -> None:
    """Ctrl-C runs the teardown; SIGKILL cannot, and the children stop when their pipe closes."""
    _project(pytester, '''
        import time

        def test_hangs(px4_vehicles, zenoh_router):
            record(px4_vehicles(count=2))
            time.sleep(300)
    ''')
    before = _testkit_children(pytester.path)
    # As at a terminal: a shell's background job (how CI may run us) starts with SIGINT
    # ignored, and Python then never turns ctrl-c into KeyboardInterrupt.
    proc = pytester.popen([*pytester._getpytestargs(), "-p", "no:cacheprovider", "test_user.py"],
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    ports_file = pytester.path / "ports.txt"
    deadline = time.monotonic() + 30
    while not ports_file.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    (ports,) = recorded_ports()
    assert len(_testkit_children(pytester.path) - before) == 2  # the emulator and the router
    assert emulators_alive(ports) == ports
    proc.send_signal(sig)
    proc.wait(30)  # the teardown stops two processes; slow on a loaded 2-core machine
    deadline = time.monotonic() + 10
    while _testkit_children(pytester.path) - before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _testkit_children(pytester.path) - before == set()
    assert emulators_alive(ports) == []


def test_zenoh_router_carries_samples_between_two_sessions(pytester: pytest.Pytester) -> None:
    _project(pytester, '''
        import json
        import time
        import zenoh

        def session(endpoint):
            config = zenoh.Config()
            config.insert_json5("mode", '"peer"')
            config.insert_json5("scouting/multicast/enabled", "false")
            config.insert_json5("connect/endpoints", json.dumps([endpoint]))
            return zenoh.open(config)

        def test_router(zenoh_router):
            assert zenoh_router.endpoint.startswith("tcp/127.0.0.1:")
            got = []
            with session(zenoh_router.endpoint) as a, session(zenoh_router.endpoint) as b:
                b.declare_subscriber("demo/**", lambda s: got.append(s.payload.to_bytes()))
                deadline = time.monotonic() + 5
                while not got and time.monotonic() < deadline:
                    a.put("demo/x", b"hello")
                    time.sleep(0.1)
            assert got and set(got) == {b"hello"}
    ''')
    _run(pytester).assert_outcomes(passed=1)


def test_parallel_workers_get_separate_vehicles(pytester: pytest.Pytester) -> None:
    """pytest-xdist: two workers start fleets at the same time, each on its own ports."""
    _project(pytester, '''
        @pytest.mark.parametrize("n", range(4))
        async def test_fly_alone(px4_vehicles, n):
            vehicles = px4_vehicles(count=2)
            record(vehicles)
            async with Mavsdk(GCS) as sdk:
                drone = await connect(sdk, vehicles[n % 2])
                assert await drone.get_system_id() == 1 + n % 2
    ''')
    _run(pytester, "-n", "2").assert_outcomes(passed=4)
    used = [p for line in recorded_ports() for p in line]
    assert len(used) == 8 and len(set(used)) == 8


def test_fleet_flight_flies_a_user_scenario_live(pytester: pytest.Pytester) -> None:
    """A whole live flight of a scenario the user wrote: two vehicles, one obstacle (~20 s)."""
    pytester.makefile(".toml", pair='''
        [scenario]
        name = "pair"
        duration_s = 8.0
        [[vehicles]]
        id = 0
        start = [0.0, 0.0, -3.0]
        target = [12.0, 0.0, -3.0]
        [[vehicles]]
        id = 1
        start = [0.0, 6.0, -3.0]
        target = [12.0, 6.0, -3.0]
        [[obstacles]]
        id = "far"
        radius_m = 2.0
        start = [60.0, 60.0, -3.0]
        velocity = [0.0, -1.0, 0.0]
    ''')
    _project(pytester, '''
        def test_flight(fleet_flight):
            result = fleet_flight("pair.toml")
            assert result.ok, result.summary
            assert result.summary["collisions"] == 0 and result.summary["all_arrived"]
            assert sorted(result.summary["vehicles"]) == ["0", "1"]
            assert result.live["decisions"] >= 0.8 * result.live["decisions_expected"]
            assert set(result.live["exit_codes"].values()) == {0}
            assert (result.out_dir / "summary.json").exists()
    ''')
    _run(pytester, timeout_s=150).assert_outcomes(passed=1)
