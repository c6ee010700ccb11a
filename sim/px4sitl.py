"""Real PX4 SITL instances (PX4's own ``px4`` binary with its SIH quadcopter), started and stopped.

A PX4 SITL folder holds ``run-sih.sh INSTANCE WORKDIR [LAT LON]`` and ``bin/px4`` (the layout of
``../shared/px4-sitl``; its README says how it was built). Instance i is PX4's multi-vehicle
SITL layout: ``MAV_SYS_ID`` i + 1, the onboard (API/offboard) link bound on udp 14580+i sending
to 14540+i (where MAVSDK listens: ``udpin://0.0.0.0:14540+i``), the GCS link bound on
18570+i sending to 14550, and three more links PX4 always opens (payload 14280+i, gimbal
13030+i, the SIH display 19450+i). PX4 sends every instance above 9 to the same 14549, so
only instances 0-9 can be told apart by port (:data:`MAX_INSTANCES`).

Why checks before the start: PX4 that cannot bind a port still starts and prints
"Ready for takeoff!", then flies without that link, so a taken port would look like a silent
vehicle. :meth:`Px4Instance.start` therefore binds each of the instance's ports first and
names the one that is taken (and, where /proc tells, the process holding it).

Every instance runs in its own process group (``stop`` signals the whole group: PX4 and the
shell it runs its start-up script in) and through :mod:`sim.tether`, so the kernel sends it
SIGTERM when the process that started it dies, even by SIGKILL. ``PR_SET_PDEATHSIG`` fires
when the *thread* that forked the child exits, so launch instances from a thread that lives
as long as they do (the main thread, or a long-lived worker): :class:`Px4Fleet` launches
every instance from the calling thread and waits for them together.
"""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Self

from .tether import tethered

__all__ = ["HOW_TO_GET_PX4", "MAX_INSTANCES", "PX4_SITL_ENV", "READY_LINE", "Px4Fleet",
           "Px4Instance", "Px4SitlError", "bound_ports", "find_px4_sitl", "free_instances",
           "param_env"]

#: The environment variable naming a PX4 SITL folder.
PX4_SITL_ENV = "PX4_SITL_DIR"
#: What PX4 prints once its estimator and commander accept an arming request.
READY_LINE = b"Ready for takeoff!"
#: Instances 0-9 have ports of their own (PX4's px4-rc.mavlink sends all others to 14549).
MAX_INSTANCES = 10
STOP_GRACE_S = 5.0
HOW_TO_GET_PX4 = (
    "To get PX4 SITL: build PX4-Autopilot (https://github.com/PX4/PX4-Autopilot) with "
    "`make px4_sitl_default`, after disabling gz_msgs, gz_bridge, gz_plugins, the uXRCE-DDS "
    "client and gyro_fft in boards/px4/sitl/default.px4board, and lay it out with run-sih.sh "
    "and bin/px4 as /work/shared/px4-sitl/README.md describes; then pass that folder (or set "
    f"${PX4_SITL_ENV} to it).")
_PARAM_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


class Px4SitlError(RuntimeError):
    """PX4 SITL is missing, cannot start or died; the message says what to do."""


def find_px4_sitl(dir: str | os.PathLike[str] | None = None) -> Path:
    """The PX4 SITL folder ``dir`` (default ``$PX4_SITL_DIR``), checked for an executable
    ``run-sih.sh`` and ``bin/px4``; Px4SitlError saying how to get PX4 otherwise."""
    if dir is None:
        env = os.environ.get(PX4_SITL_ENV)
        if not env:
            raise Px4SitlError(f"no PX4 SITL folder given and ${PX4_SITL_ENV} is not set. "
                               + HOW_TO_GET_PX4)
        dir = env
    path = Path(dir).expanduser().resolve()
    if not path.is_dir():
        raise Px4SitlError(f"PX4 SITL folder {path} does not exist. {HOW_TO_GET_PX4}")
    for rel in ("run-sih.sh", "bin/px4"):
        file = path / rel
        if not file.is_file():
            raise Px4SitlError(f"{path} is not a PX4 SITL folder: it has no {rel}. "
                               + HOW_TO_GET_PX4)
        if not os.access(file, os.X_OK):
            raise Px4SitlError(f"{file} is not executable (chmod +x it, or rebuild). "
                               + HOW_TO_GET_PX4)
    return path


def bound_ports(instance: int) -> dict[str, int]:
    """The UDP ports PX4 SITL instance ``instance`` binds (px4-rc.mavlink), by link."""
    return {"onboard": 14580 + instance, "gcs": 18570 + instance, "payload": 14280 + instance,
            "gimbal": 13030 + instance, "sih_display": 19450 + instance}


def _taken(instance: int) -> tuple[str, int] | None:
    """The first (link, port) of ``instance`` that cannot be bound now, else None."""
    for link, port in bound_ports(instance).items():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("0.0.0.0", port))
            except OSError:
                return link, port
    return None


def free_instances(count: int) -> list[int]:
    """``count`` instance numbers whose ports are all free now, from the highest down (tests
    and the testkit, beside other PX4s on this machine): ``fleet-sim run --px4-sitl`` flies
    vehicle i as instance i, so the low numbers are left to it. Px4SitlError if fewer are
    free."""
    free = [i for i in range(MAX_INSTANCES - 1, -1, -1) if _taken(i) is None]
    if len(free) < count:
        raise Px4SitlError(f"{count} PX4 SITL instances wanted but only {len(free)} of "
                           f"0-{MAX_INSTANCES - 1} have free ports ({sorted(free)}): other PX4 "
                           "or emulator instances run here; stop some or ask for fewer")
    return free[:count]


def param_env(params: Mapping[str, float | int]) -> dict[str, str]:
    """``PX4_PARAM_<NAME>`` environment entries (PX4's rcS sets each at start). Whole numbers
    are written without a fraction, since ``param set`` of an INT32 parameter refuses "5.0";
    ValueError for a name PX4 cannot have or a value that is not a finite number."""
    env: dict[str, str] = {}
    for name, value in params.items():
        if not _PARAM_NAME.match(name):
            raise ValueError(f"PX4 parameter name {name!r}: PX4 names are 1-16 characters of "
                             "A-Z, 0-9 and _, starting with a letter")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value):
            raise ValueError(f"PX4 parameter {name}: {value!r} is not a finite number")
        env[f"PX4_PARAM_{name}"] = str(int(value)) if float(value).is_integer() else repr(float(value))
    return env


class Px4Instance:
    """One PX4 SITL instance: ``start()``, ``stop()``; where to reach it.

    sitl_dir: a PX4 SITL folder (:func:`find_px4_sitl` checks it). instance: 0-9 (the ports
    and ``MAV_SYS_ID`` = instance + 1). workdir: PX4's working folder (parameters, logs);
    give each instance its own, empty for a fresh start (PX4 keeps parameters there).
    lat_deg, lon_deg: the spawn point (SIH_LOC_LAT0/LON0; default PX4's, 47.397742, 8.545594);
    alt_m: the ground's altitude AMSL there (SIH_LOC_H0; default PX4's).
    params: PX4 parameters set at start (``{"COM_OF_LOSS_T": 1}``). log_path: PX4's console
    output (default ``workdir/px4.log``).
    """

    def __init__(self, sitl_dir: str | os.PathLike[str], instance: int, workdir: Path,
                 lat_deg: float | None = None, lon_deg: float | None = None,
                 params: Mapping[str, float | int] | None = None,
                 log_path: Path | None = None, alt_m: float | None = None) -> None:
        if isinstance(instance, bool) or not isinstance(instance, int) or \
                not 0 <= instance < MAX_INSTANCES:
            raise ValueError(f"PX4 SITL instance must be 0-{MAX_INSTANCES - 1}, got {instance!r} "
                             f"(PX4 sends every instance above {MAX_INSTANCES - 1} to one port)")
        if (lat_deg is None) != (lon_deg is None):
            raise ValueError("give both lat_deg and lon_deg, or neither")
        if lat_deg is not None and lon_deg is not None and not (
                math.isfinite(lat_deg) and math.isfinite(lon_deg) and abs(lat_deg) <= 90
                and abs(lon_deg) <= 180):
            raise ValueError(f"spawn point {lat_deg}, {lon_deg} is not a latitude/longitude")
        self.sitl_dir = find_px4_sitl(sitl_dir)
        self.instance = instance
        self.workdir = Path(workdir)
        self.lat_deg, self.lon_deg = lat_deg, lon_deg
        if alt_m is not None and not (math.isfinite(alt_m) and -500.0 <= alt_m <= 10_000.0):
            raise ValueError(f"spawn altitude {alt_m} m AMSL is out of range")
        self.alt_m = alt_m
        self.params = {**({} if alt_m is None else {"SIH_LOC_H0": alt_m}), **dict(params or {})}
        self._env = param_env(self.params)  # checked now, not at start
        self.log_path = Path(log_path) if log_path is not None else self.workdir / "px4.log"
        self._proc: subprocess.Popen[bytes] | None = None
        self._log_offset = 0

    # ---- where to reach it -------------------------------------------------------------------
    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def api_port(self) -> int:
        """Where PX4's onboard (API/offboard) link sends: the companion's or MAVSDK's port."""
        return 14540 + self.instance

    @property
    def mavsdk_url(self) -> str:
        """For MAVSDK's ``add_any_connection`` (and a fleet file's ``mavlink_url``)."""
        return f"udpin://0.0.0.0:{self.api_port}"

    @property
    def pymavlink_url(self) -> str:
        return f"udpin:0.0.0.0:{self.api_port}"

    @property
    def gcs_port(self) -> int:
        """Where PX4's GCS link sends (every instance: QGroundControl's 14550)."""
        return 14550

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def process(self) -> subprocess.Popen[bytes] | None:
        """PX4's process once launched (the leader of its process group), for watchers."""
        return self._proc

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    @property
    def returncode(self) -> int | None:
        """PX4's exit code once it has exited (negative: the signal), else None."""
        return None if self._proc is None else self._proc.poll()

    # ---- lifecycle -----------------------------------------------------------------------------
    def check_ports(self, api_port: bool = False) -> None:
        """Px4SitlError naming the first of this instance's UDP ports that is taken; with
        ``api_port`` also where its client is to listen (14540+i), for a caller that starts
        that client after PX4 (a port held there would leave the client deaf)."""
        taken = _taken(self.instance)
        if taken is not None:
            link, port = taken
            owner = _port_owner(port)
            raise Px4SitlError(
                f"udp {port} (PX4 instance {self.instance}'s {link} link) is taken"
                f"{f' by {owner}' if owner else ''}: another PX4 or emulator instance "
                f"{self.instance} runs. Stop it, or use another instance number")
        if api_port:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                try:
                    probe.bind(("0.0.0.0", self.api_port))
                except OSError:
                    owner = _port_owner(self.api_port)
                    raise Px4SitlError(
                        f"udp {self.api_port} (where PX4 instance {self.instance}'s client, "
                        f"e.g. a companion or MAVSDK, listens) is taken"
                        f"{f' by {owner}' if owner else ''}: another client of instance "
                        f"{self.instance} runs. Stop it, or use another instance number"
                    ) from None

    def launch(self) -> None:
        """Check the ports and start PX4 (returns at once; :meth:`wait_ready` waits)."""
        if self.alive:
            raise Px4SitlError(f"PX4 instance {self.instance} is already running (pid {self.pid})")
        self.check_ports()
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        argv = [str(self.sitl_dir / "run-sih.sh"), str(self.instance), str(self.workdir.resolve())]
        if self.lat_deg is not None:
            argv += [repr(self.lat_deg), repr(self.lon_deg)]
        self._log_offset = self.log_path.stat().st_size if self.log_path.exists() else 0
        with open(self.log_path, "ab") as log:
            self._proc = subprocess.Popen(tethered(argv), stdout=log, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, start_new_session=True,
                                          env={**os.environ, **self._env})

    def ready(self) -> bool:
        """PX4 printed "Ready for takeoff!" since :meth:`launch`; Px4SitlError if it exited."""
        if self._proc is None:
            raise Px4SitlError(f"PX4 instance {self.instance} was not started")
        if READY_LINE in self._output():
            return True
        if self._proc.poll() is not None:
            raise Px4SitlError(f"PX4 instance {self.instance} exited with code "
                               f"{self._proc.returncode} before it was ready{self.log_tail()}")
        return False

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Until PX4 is ready; on timeout or exit it is stopped and Px4SitlError quotes its log."""
        deadline = time.monotonic() + timeout_s
        try:
            while not self.ready():
                if time.monotonic() > deadline:
                    raise Px4SitlError(
                        f"PX4 instance {self.instance} was not ready within {timeout_s:g} s "
                        f"(no {READY_LINE.decode()!r}); a loaded machine needs a longer "
                        f"ready timeout{self.log_tail()}")
                time.sleep(0.1)
        except Px4SitlError:
            self.stop()
            raise

    def start(self, ready_timeout_s: float = 30.0) -> Self:
        """Check the ports, start PX4 and wait until it is ready for takeoff."""
        self.launch()
        self.wait_ready(ready_timeout_s)
        return self

    def signal(self, sig: int) -> None:
        """Send ``sig`` to PX4's process group (e.g. SIGKILL, as a crash)."""
        if self._proc is not None:
            try:
                os.killpg(self._proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, grace_s: float = STOP_GRACE_S) -> int | None:
        """SIGTERM PX4's group, SIGKILL after ``grace_s``; PX4's exit code (idempotent)."""
        proc = self._proc
        if proc is None:
            return None
        for sig in (signal.SIGTERM, signal.SIGKILL):
            self.signal(sig)
            try:
                proc.wait(grace_s)
                break
            except subprocess.TimeoutExpired:
                continue
        code = proc.wait()
        self.signal(signal.SIGKILL)  # anything left in the group (rcS's shell, its clients)
        return code

    def log_tail(self, lines: int = 20) -> str:
        tail = self._output().decode(errors="replace").splitlines()[-lines:]
        return f"\n--- last lines of {self.log_path} ---\n" + "\n".join(tail) if tail else ""

    def _output(self) -> bytes:
        try:
            with open(self.log_path, "rb") as log:
                log.seek(self._log_offset)
                return log.read()
        except OSError:
            return b""

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def __repr__(self) -> str:
        state = f"pid {self.pid}" if self.alive else "stopped"
        return f"Px4Instance({self.instance}, sysid {self.system_id}, {self.mavsdk_url!r}, {state})"


class Px4Fleet:
    """N PX4 SITL instances started side by side (``with Px4Fleet(...) as fleet: fleet[0]``).

    instances: the instance numbers (default 0..count-1). workdir: a folder; instance i works
    in ``workdir/px4_i``. spawns: one (lat, lon), (lat, lon, ground alt AMSL) or None per
    instance. params: for every instance; per_instance_params: more for instance i (they win).
    log_dir: instance i logs to ``log_dir/px4_i.log`` (default: in its workdir).
    All are launched from the calling thread at once and then waited for together (ready takes
    5-10 s each here, so N take about as long as one). If any fails, all are stopped and
    Px4SitlError raised; with ``start(keep_going=True)`` the others run on and
    :attr:`failed` says which failed and why.
    """

    def __init__(self, sitl_dir: str | os.PathLike[str], count: int | None = None, *,
                 workdir: Path, instances: Sequence[int] | None = None,
                 spawns: Sequence[tuple[float, float] | None] | None = None,
                 params: Mapping[str, float | int] | None = None,
                 per_instance_params: Mapping[int, Mapping[str, float | int]] | None = None,
                 log_dir: Path | None = None) -> None:
        if instances is None:
            if count is None or count < 1:
                raise ValueError(f"count must be at least 1, got {count!r}")
            instances = list(range(count))
        if len(set(instances)) != len(instances):
            raise ValueError(f"instances must differ: {list(instances)}")
        if spawns is not None and len(spawns) != len(instances):
            raise ValueError(f"{len(spawns)} spawn points for {len(instances)} instances")
        workdir = Path(workdir)
        extra = per_instance_params or {}
        self.instances: list[Px4Instance] = []
        for k, i in enumerate(instances):
            spawn = spawns[k] if spawns is not None else None
            lat, lon, alt = (None, None, None) if spawn is None else \
                (spawn[0], spawn[1], spawn[2] if len(spawn) > 2 else None)  # type: ignore[misc]
            self.instances.append(Px4Instance(
                sitl_dir, i, workdir / f"px4_{i}", lat, lon,
                params={**(params or {}), **extra.get(i, {})}, alt_m=alt,
                log_path=None if log_dir is None else Path(log_dir) / f"px4_{i}.log"))
        #: Instance -> why it did not start (``start(keep_going=True)``).
        self.failed: dict[int, str] = {}

    @property
    def running(self) -> list[Px4Instance]:
        """The instances that started (all of them, unless ``keep_going`` let some fail)."""
        return [px4 for px4 in self.instances if px4.instance not in self.failed]

    def start(self, ready_timeout_s: float = 60.0, keep_going: bool = False,
              api_ports: bool = False) -> Self:
        """Launch every instance and wait until all are ready. An instance that cannot (a taken
        port, an early exit, the timeout) raises Px4SitlError with every instance stopped, or
        with ``keep_going`` is stopped and noted in :attr:`failed` while the others run on
        (Px4SitlError only when none started). ``api_ports``: also check each instance's
        client port is free (:meth:`Px4Instance.check_ports`)."""
        self.failed = {}
        try:
            for px4 in self.instances:  # every taken port before anything starts
                try:
                    px4.check_ports(api_ports)
                except Px4SitlError as exc:
                    if not keep_going:
                        raise
                    self.failed[px4.instance] = str(exc)
            for px4 in self.running:
                px4.launch()
            deadline = time.monotonic() + ready_timeout_s
            waiting = self.running
            while waiting:
                still: list[Px4Instance] = []
                for px4 in waiting:
                    try:
                        if not px4.ready():
                            still.append(px4)
                    except Px4SitlError as exc:
                        if not keep_going:
                            raise
                        px4.stop()
                        self.failed[px4.instance] = str(exc)
                waiting = still
                if waiting and time.monotonic() > deadline:
                    late = [p.instance for p in waiting]
                    why = (f"PX4 instances {late} were not ready within {ready_timeout_s:g} s; a "
                           f"loaded machine needs a longer ready timeout{waiting[0].log_tail()}")
                    if not keep_going:
                        raise Px4SitlError(why)
                    for px4 in waiting:
                        px4.stop()
                        self.failed[px4.instance] = why
                    waiting = []
                time.sleep(0.1)
            if not self.running:
                raise Px4SitlError("no PX4 instance started: " + "; ".join(self.failed.values()))
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> dict[int, int | None]:
        """SIGTERM every instance at once, then wait (SIGKILL after the grace); exit codes."""
        for px4 in self.instances:
            px4.signal(signal.SIGTERM)
        return {px4.instance: px4.stop() for px4 in self.instances}

    def __getitem__(self, index: int) -> Px4Instance:
        return self.instances[index]

    def __iter__(self) -> Iterator[Px4Instance]:
        return iter(self.instances)

    def __len__(self) -> int:
        return len(self.instances)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


def _port_owner(port: int) -> str | None:
    """``pid N (name)`` of a process holding udp ``port``, where /proc shows it (best effort)."""
    inodes: set[str] = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            cols = row.split()
            if len(cols) > 9 and int(cols[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(f"socket:[{cols[9]}]")
    if not inodes:
        return None
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for fd in (proc / "fd").iterdir():
                if os.readlink(fd) in inodes:
                    name = (proc / "comm").read_text().strip()
                    return f"pid {proc.name} ({name})"
        except OSError:
            continue
    return None
