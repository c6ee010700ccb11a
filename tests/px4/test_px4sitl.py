"""sim.px4sitl: finding PX4 SITL, the port check, start/ready/stop (fake PX4 scripts), and one
real PX4 SITL start (skipped only when PX4 SITL is absent: the px4_sitl_dir fixture)."""

from __future__ import annotations

import os
import socket
import stat
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from sim.px4sitl import (
    PX4_SITL_ENV,
    Px4Fleet,
    Px4Instance,
    Px4SitlError,
    bound_ports,
    find_px4_sitl,
    free_instances,
    param_env,
)


def fake_sitl(root: Path, script: str) -> Path:
    """A folder shaped like PX4 SITL whose run-sih.sh runs ``script`` (bash)."""
    (root / "bin").mkdir(parents=True)
    for rel, body in (("run-sih.sh", f"#!/usr/bin/env bash\n{script}\n"),
                      ("bin/px4", "#!/bin/sh\nexit 0\n")):
        (root / rel).write_text(body)
        (root / rel).chmod((root / rel).stat().st_mode | stat.S_IXUSR)
    return root


def test_find_without_dir_or_env_says_how_to_get_px4(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(PX4_SITL_ENV, raising=False)
    with pytest.raises(Px4SitlError, match=rf"\${PX4_SITL_ENV} is not set.*make px4_sitl_default"):
        find_px4_sitl()


def test_find_names_what_is_missing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(Px4SitlError, match="does not exist.*gz_bridge"):
        find_px4_sitl(tmp_path / "nowhere")
    with pytest.raises(Px4SitlError, match="no run-sih.sh"):
        find_px4_sitl(tmp_path)
    root = fake_sitl(tmp_path / "sitl", "exit 0")
    (root / "bin/px4").chmod(0o644)
    with pytest.raises(Px4SitlError, match=r"bin/px4 is not executable"):
        find_px4_sitl(root)
    (root / "bin/px4").unlink()
    with pytest.raises(Px4SitlError, match=r"no bin/px4.*uXRCE-DDS"):
        find_px4_sitl(root)
    monkeypatch.setenv(PX4_SITL_ENV, str(tmp_path / "nowhere"))
    with pytest.raises(Px4SitlError, match="does not exist"):
        find_px4_sitl()


def test_find_takes_the_env_var(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = fake_sitl(tmp_path / "sitl", "exit 0")
    monkeypatch.setenv(PX4_SITL_ENV, str(root))
    assert find_px4_sitl() == root.resolve()


def test_taken_port_is_named_and_nothing_starts(tmp_path: Path) -> None:
    root = fake_sitl(tmp_path / "sitl", f"touch {tmp_path}/started")
    instance = free_instances(1)[0]
    port = bound_ports(instance)["gcs"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", port))
        px4 = Px4Instance(root, instance, tmp_path / "work")
        with pytest.raises(Px4SitlError, match=rf"udp {port} \(PX4 instance {instance}'s gcs "
                                               rf"link\) is taken by pid {os.getpid()} .*"
                                               rf"another PX4 or emulator instance {instance}"):
            px4.start(5.0)
        with pytest.raises(Px4SitlError, match=f"udp {port}"):
            Px4Fleet(root, instances=[instance], workdir=tmp_path / "fleet").start(5.0)
    assert not (tmp_path / "started").exists()


def test_ready_stop_and_group_kill_with_a_fake_px4(tmp_path: Path) -> None:
    """The ready line is waited for, the spawn point and params reach the environment, and
    stop ends the whole group (a child the script left behind too)."""
    root = fake_sitl(tmp_path / "sitl", 'echo "args $* lat $PX4_PARAM_COM_OF_LOSS_T"; '
                                        'sleep 1000 & sleep 0.5; echo "Ready for takeoff!"; wait')
    instance = free_instances(1)[0]
    px4 = Px4Instance(root, instance, tmp_path / "work", 47.5, 8.5, params={"COM_OF_LOSS_T": 2})
    assert (px4.system_id, px4.api_port, px4.mavsdk_url) == \
        (instance + 1, 14540 + instance, f"udpin://0.0.0.0:{14540 + instance}")
    px4.start(10.0)
    assert px4.alive and px4.returncode is None
    log = px4.log_path.read_text()
    assert f"args {instance} {(tmp_path / 'work').resolve()} 47.5 8.5 lat 2" in log
    group = os.getpgid(px4.pid)  # type: ignore[arg-type]
    assert px4.stop() is not None and not px4.alive
    deadline = time.monotonic() + 5.0  # the orphaned sleep is a zombie until init reaps it
    while time.monotonic() < deadline:
        try:
            os.killpg(group, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        pytest.fail(f"process group {group} outlived stop()")


def test_early_exit_and_timeout_quote_the_log(tmp_path: Path) -> None:
    instance = free_instances(1)[0]
    dead = fake_sitl(tmp_path / "dead", 'echo "ERROR [init] no such airframe"; exit 3')
    with pytest.raises(Px4SitlError, match=r"exited with code 3 before it was ready(.|\n)*"
                                           r"no such airframe"):
        Px4Instance(dead, instance, tmp_path / "w1").start(10.0)
    slow = fake_sitl(tmp_path / "slow", 'echo "INFO still booting"; sleep 1000')
    px4 = Px4Instance(slow, instance, tmp_path / "w2")
    # 2 s: at load 17 on 2 cores the fake's shell had not printed its line within 0.5 s.
    with pytest.raises(Px4SitlError, match=r"not ready within 2 s(.|\n)*still booting"):
        px4.start(2.0)
    assert not px4.alive  # stopped, not left running


def test_param_env_checks_and_formats() -> None:
    assert param_env({"COM_OF_LOSS_T": 1.0, "MPC_XY_VEL_MAX": 13.5, "SDLOG_MODE": -1}) == {
        "PX4_PARAM_COM_OF_LOSS_T": "1", "PX4_PARAM_MPC_XY_VEL_MAX": "13.5",
        "PX4_PARAM_SDLOG_MODE": "-1"}
    for bad in ({"COM_OF_LOSS_T": float("nan")}, {"lower": 1}, {"A" * 17: 1},
                {"X; rm -rf": 1}, {"COM_OF_LOSS_T": True}):
        with pytest.raises(ValueError):
            param_env(bad)  # type: ignore[arg-type]


@pytest.mark.px4
def test_real_px4_starts_sends_heartbeats_and_stops(px4_sitl_dir: Path, tmp_path: Path) -> None:
    """A real PX4 SITL instance gets ready, heartbeats on its API port as its sysid, takes
    the params it was given, and stops on SIGTERM."""
    instance = free_instances(1)[0]
    px4 = Px4Instance(px4_sitl_dir, instance, tmp_path / "px4", params={"COM_OF_LOSS_T": 3})
    link = mavutil.mavlink_connection(px4.pymavlink_url, source_system=250)
    try:
        px4.start(60.0)
        hb = link.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and hb.get_srcSystem() == px4.system_id
        link.mav.param_request_read_send(px4.system_id, 1, b"COM_OF_LOSS_T", -1)
        value = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=10)
        assert value is not None and value.param_id == "COM_OF_LOSS_T" and value.param_value == 3.0
    finally:
        link.close()
        code = px4.stop()
    assert code is not None and not px4.alive


def test_px4_dies_with_the_process_that_started_it(tmp_path: Path) -> None:
    """SIGKILL of the starter (no clean-up runs) still ends PX4: the tether's PDEATHSIG."""
    import signal
    import subprocess
    import sys

    root = fake_sitl(tmp_path / "sitl", 'echo "Ready for takeoff!"; exec sleep 1000')
    instance = free_instances(1)[0]
    code = (f"from pathlib import Path; from sim.px4sitl import Px4Instance; "
            f"p = Px4Instance({str(root)!r}, {instance}, Path({str(tmp_path / 'w')!r})).start(10); "
            f"print(p.pid, flush=True); import time; time.sleep(1000)")
    starter = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                               cwd=Path(__file__).resolve().parents[2])
    try:
        pid = int(starter.stdout.readline())  # type: ignore[union-attr]
        os.kill(pid, 0)
        starter.send_signal(signal.SIGKILL)
        starter.wait()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        else:
            os.kill(pid, signal.SIGKILL)
            pytest.fail("PX4 outlived the process that started it")
    finally:
        starter.kill()


def test_a_taken_client_port_is_named_when_asked(tmp_path: Path) -> None:
    """The runner starts each companion after its PX4: a port held where the companion is to
    listen is named before PX4 starts (and ignored unless asked: a test's client may bind it
    first)."""
    root = fake_sitl(tmp_path / "sitl", 'echo "Ready for takeoff!"; exec sleep 1000')
    instance = free_instances(1)[0]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("0.0.0.0", 14540 + instance))
        fleet = Px4Fleet(root, instances=[instance], workdir=tmp_path / "w")
        with pytest.raises(Px4SitlError, match=rf"udp {14540 + instance} \(where PX4 instance "
                                               rf"{instance}'s client.*is taken by pid {os.getpid()}"):
            fleet.start(5.0, api_ports=True)
        fleet.start(5.0)
        assert fleet[0].alive
        fleet.stop()
