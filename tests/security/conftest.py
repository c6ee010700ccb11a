"""Real certificates for the security tests: one fleet authority with every role, a second
authority, and an expired certificate; sessions opened as the daemons open them."""

from __future__ import annotations

import datetime as dt
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest
import zenoh

from companion import pki
from companion.bus import zenoh_config
from companion.config import ZenohSettings
from sim.ports import free_tcp_port

FLEET = "sec"
MEMBERS = [0, 1, 3]
ROLES = ["router", "vehicle-0", "vehicle-1", "vehicle-3", "mission", "tracker", "monitor",
         "replay"]


@pytest.fixture(scope="session")
def authority(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("pki")
    pki.init_ca(directory, FLEET, days=1.0)
    for role in ROLES:
        pki.issue(directory, role, days=1.0)
    return directory


@pytest.fixture(scope="session")
def airspace_fleets(tmp_path_factory: pytest.TempPathFactory, authority: Path) -> dict[str, Path]:
    """Credentials the fleet authority issued for two more fleets of its airspace: ``other``
    (admitted by the tests' fleet) and ``intruder`` (not admitted), each a vehicle 3."""
    folders = {}
    for fleet in ("other", "intruder"):
        folders[fleet] = tmp_path_factory.mktemp(fleet)
        for role in ("vehicle-3", "mission"):
            pki.issue(authority, role, days=1.0, fleet=fleet, into=folders[fleet])
    return folders


@pytest.fixture(scope="session")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another authority that also issued a ``vehicle-1``."""
    directory = tmp_path_factory.mktemp("foreign")
    pki.init_ca(directory, FLEET, days=1.0)
    pki.issue(directory, "vehicle-1", days=1.0)
    return directory


@pytest.fixture(scope="session")
def expired(tmp_path_factory: pytest.TempPathFactory, authority: Path) -> Path:
    """The fleet authority's own ``vehicle-1`` certificate, expired yesterday."""
    directory = tmp_path_factory.mktemp("expired")
    for name in (pki.CA_CERT, pki.CA_KEY):
        (directory / name).write_bytes((authority / name).read_bytes())
    pki.issue(directory, "vehicle-1", days=1.0,
              not_before=dt.datetime.now(dt.UTC) - dt.timedelta(days=2))
    return directory


def settings(directory: Path, role: str, mode: str = "client", connect: list[str] = (),
             listen: list[str] = (), ca_from: Path | None = None,
             airspace: bool = False) -> ZenohSettings:
    c = pki.credentials(directory, role)
    return ZenohSettings(mode=mode, connect=list(connect), listen=list(listen),
                         tls_ca=str((ca_from or directory) / pki.CA_CERT),
                         tls_certificate=str(c.certificate_pem),
                         tls_private_key=str(c.private_key_pem), airspace=airspace)


class Sessions:
    """Opens sessions and closes them all at teardown."""

    def __init__(self) -> None:
        self.opened: list[zenoh.Session] = []

    def open(self, config: zenoh.Config) -> zenoh.Session:
        session = zenoh.open(config)
        self.opened.append(session)
        return session

    def role(self, directory: Path, role: str, fleet: str = FLEET, admit: Sequence[str] = (),
             **kwargs: object) -> zenoh.Session:
        """A session as ``role`` (credentials in ``directory``) whose access control is fleet
        ``fleet``'s, admitting ``admit`` in an airspace."""
        mode = str(kwargs.get("mode", "client"))
        return self.open(zenoh_config(settings(directory, role, **kwargs), mode, fleet, MEMBERS,
                                      admit))

    def close(self) -> None:
        for session in self.opened:
            session.close()


@pytest.fixture
def sessions() -> Iterator[Sessions]:
    s = Sessions()
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def router(sessions: Sessions, authority: Path) -> str:
    """A secured router on a free loopback port; returns its endpoint."""
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    sessions.role(authority, "router", mode="router", listen=[endpoint])
    return endpoint


class Inbox:
    """Every (key, payload) a subscriber got, thread-safe."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._lock = threading.Lock()
        self._got: list[tuple[str, bytes]] = []
        self._sub = session.declare_subscriber(key_expr, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._got.append((str(sample.key_expr), sample.payload.to_bytes()))

    @property
    def got(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self._got)

    def wait_for(self, item: tuple[str, bytes], put: Callable[[], None] | None = None,
                 timeout_s: float = 10.0) -> bool:
        """True once ``item`` arrived; ``put`` is repeated meanwhile (a first put can be lost)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if put is not None:
                put()
            time.sleep(0.05)
            if item in self.got:
                return True
        return False
