"""Shared test set-up."""

# Hypothesis's pytest plugin imports this lazily while printing the summary, after the tests'
# MAVSDK and Zenoh threads have run; pytest then rewrites it with ast.parse, which on CPython
# 3.11.7 can fail with "SystemError: AST constructor recursion depth mismatch" and turn a green
# run red. Importing it at collection time, before any thread exists, avoids that late parse.
import hypothesis.internal.observability  # noqa: F401


def pytest_sessionstart(session: object) -> None:
    """The avoidance kernels compiled (or loaded from numba's cache) once, before any test: on
    a fresh clone the emulated fleets' companions would otherwise all compile at once."""
    from companion import kernels

    kernels.warm_up()


# ---- real PX4 SITL (sim.px4sitl) ---------------------------------------------------------------
import os  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

#: Where a checkout next to ``../shared`` finds PX4 SITL when $PX4_SITL_DIR is not set.
DEFAULT_PX4_SITL_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "px4-sitl"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "px4: needs real PX4 SITL (the px4_sitl_dir fixture; "
                                       "skipped with the reason when it is absent)")


@pytest.fixture(scope="session")
def px4_sitl_dir() -> Path:
    """The PX4 SITL folder for tests that fly real PX4: ``$PX4_SITL_DIR``, else
    ``../shared/px4-sitl`` next to the repository. Absent: the test is skipped, saying so and
    how to get PX4. ``$PX4_SITL_DIR`` set to something that is not PX4 SITL fails the test
    (a CI that asks for PX4 must not pass without it)."""
    from sim.px4sitl import HOW_TO_GET_PX4, PX4_SITL_ENV, Px4SitlError, find_px4_sitl

    env = os.environ.get(PX4_SITL_ENV)
    if env:
        try:
            return find_px4_sitl(env)
        except Px4SitlError as exc:
            pytest.fail(f"${PX4_SITL_ENV}={env}: {exc}")
    try:
        return find_px4_sitl(DEFAULT_PX4_SITL_DIR)
    except Px4SitlError:
        pytest.skip(f"real PX4 SITL absent: ${PX4_SITL_ENV} is not set and "
                    f"{DEFAULT_PX4_SITL_DIR} is not a PX4 SITL folder. {HOW_TO_GET_PX4}")


# ---- the SITL's fixed ports, one user at a time ---------------------------------------------------
import contextlib  # noqa: E402
import fcntl  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from contextlib import AbstractContextManager as ContextManager  # noqa: E402

#: Held by every test that flies on the SITL layout's fixed UDP ports (PX4 SITL instance i's
#: 14540+i, 14580+i and 18570+i; the compose fleet on the host's network): two of them on the
#: two pytest-xdist workers at once took each other's ports (``fleet-sim run --px4-sitl``'s
#: vehicle 0 was left out, "udp 14580 ... is taken", while the compose fleet flew). Everything
#: else takes free ports (sim.ports) or free PX4 instances from 9 down, and needs no lock.
SITL_PORTS_LOCK = Path(tempfile.gettempdir()) / "formation-companion-sitl-ports.lock"
#: Longer than a compose flight holds the ports (``up`` to ``down``: about 3 minutes).
SITL_PORTS_WAIT_S = 420.0


@contextlib.contextmanager
def _holding_sitl_ports(wait_s: float = SITL_PORTS_WAIT_S) -> Iterator[None]:
    with SITL_PORTS_LOCK.open("a") as lock:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    pytest.fail(f"the SITL's fixed ports stayed in use by another test for "
                                f"{wait_s:g} s ({SITL_PORTS_LOCK} is locked)")
                time.sleep(0.5)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def sitl_ports() -> Callable[[], ContextManager[None]]:
    """``with sitl_ports():`` around whatever uses the SITL's fixed ports (above)."""
    return _holding_sitl_ports


# ---- one flight at a time (make test: -n 2 --dist loadgroup) -----------------------------------
#: Modules whose tests fly formations of three or more vehicles in real time: an emulator,
#: companions, a router and mission control as real processes, or the compose fleet in
#: containers. Their tolerances were measured with the machine to themselves, so ``make test``
#: runs them one after another, as one ``xdist_group``, on one pytest-xdist worker, while the
#: other worker runs everything else: unit tests, single-emulator tests, the conformance suite,
#: and the light flights (one or two vehicles, real PX4's one-vehicle flights, the runner's
#: stop and kill), which cost that worker a third of a core beside a formation flight.
FLIGHT_MODULES = frozenset({
    "tests/companion/test_airspace_live.py",
    "tests/companion/test_chaos.py",
    "tests/companion/test_commands_live.py",
    "tests/companion/test_live.py",
    "tests/companion/test_pack_live.py",
    "tests/companion/test_routes_live.py",
    "tests/deploy/test_compose_flight.py",
    "tests/deploy/test_separate_hosts.py",
    "tests/monitor/test_monitor_flight.py",
    "tests/security/test_live_spoof.py",
})
FLIGHTS_GROUP = "flights"
_ROOT = Path(__file__).resolve().parents[1]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.resolve().relative_to(_ROOT).as_posix() in FLIGHT_MODULES \
                and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(FLIGHTS_GROUP))
