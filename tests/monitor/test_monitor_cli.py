"""First use of the command lines: every bad argument or setup failure is a clear message and
exit 2, before anything is opened or with everything opened closed again (the process exits
by itself: a hang fails the subprocess timeout). No fleet is needed; nothing listens."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli import main as companion_main
from sim.ports import free_tcp_port

pytestmark = pytest.mark.timeout(60)


def companion(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True,
                          text=True, timeout=20)


def test_a_bad_web_address_is_refused_before_anything_opens():
    proc = companion("monitor", "--insecure", "--fleet", "x", "--connect", "tcp/127.0.0.1:9", "--web", "host:http")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "--web expects PORT (loopback) or HOST:PORT (e.g. 127.0.0.1:8080), got 'host:http'" \
        in proc.stderr


def test_a_taken_web_port_closes_everything_and_leaves_no_recording(tmp_path: Path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        record = tmp_path / "r.mcap"
        proc = companion("monitor", "--insecure", "--fleet", "x", "--listen", f"tcp/127.0.0.1:{free_tcp_port()}",
                         "--web", f"127.0.0.1:{port}", "--record", str(record), "--no-table")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"cannot serve the page on 127.0.0.1:{port}: Address already in use" in proc.stderr
    assert not record.exists()


def test_an_unreachable_router_is_exit_2_and_the_recording_is_removed(tmp_path: Path):
    record = tmp_path / "r.mcap"
    proc = companion("monitor", "--insecure", "--fleet", "x", "--mode", "client", "--connect",
                     f"tcp/127.0.0.1:{free_tcp_port()}", "--record", str(record), "--no-table")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "cannot join the fleet's bus (client" in proc.stderr and not record.exists()


@pytest.mark.parametrize("args, message", [
    (["--fleet", "x", "--once"], "no way to reach the fleet: give --connect ENDPOINT"),
    (["--fleet", "x", "--connect", "tcp/localhost"], "bad Zenoh endpoint 'tcp/localhost'"),
    (["--fleet", "x", "--mode", "client"], "client mode needs --connect ENDPOINT"),
    (["--fleet", "*", "--connect", "tcp/127.0.0.1:9"], "--fleet '*': a fleet name is 1-64 letters"),
    (["--fleet", "x", "--connect", "tcp/127.0.0.1:9", "--refresh-hz", "nan"],
     "--refresh-hz must be a finite number > 0, got nan"),
    (["--fleet", "x", "--connect", "tcp/127.0.0.1:9", "--once", "--web", "127.0.0.1:0"],
     "no --web or --record with it"),
    (["--config", "missing.toml"], "missing.toml: no such config file"),
])
def test_monitor_arguments_that_cannot_work_are_refused(args, message, capsys):
    assert companion_main(["monitor", "--insecure", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Errno" not in err


def test_check_names_a_missing_file_and_documents_its_options(capsys, tmp_path: Path):
    assert companion_main(["check", "--config", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"companion: {tmp_path / 'missing.toml'}: no such config file"
    assert companion_main(["check", "--config", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        companion_main(["check", "--help"])
    text = capsys.readouterr().out
    assert "--config CONFIG    fleet file" in text and "--vehicle VEHICLE  check only" in text


def test_run_help_names_the_exit_codes_and_the_setup_wait(capsys):
    with pytest.raises(SystemExit):
        companion_main(["run", "--help"])
    text = capsys.readouterr().out
    assert "mission.setup_timeout_s (default 60 s)" in text
    for code in ("0  stopped by SIGINT/SIGTERM", "1  the vehicle", "could not be set up",
                 "2  bad config or arguments"):
        assert code in text


def test_an_unknown_log_level_is_refused(capsys):
    from sim.cli import main as sim_main

    with pytest.raises(SystemExit) as exit_:
        sim_main(["vehicles", "--log-level", "bogus"])
    assert exit_.value.code == 2
    assert "invalid choice: 'BOGUS'" in capsys.readouterr().err


def test_replay_refuses_a_missing_broken_or_empty_recording_and_an_unreachable_bus(
        tmp_path: Path, capsys):
    from companion.monitor.record import Recorder
    from sim.cli import main as sim_main

    bus = ["--insecure", "--connect", "tcp/127.0.0.1:9"]
    assert sim_main(["replay", str(tmp_path / "missing.mcap"), *bus]) == 2
    assert capsys.readouterr().err.strip().endswith("missing.mcap: no such file")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert sim_main(["replay", str(junk), *bus]) == 2
    assert "junk.mcap: not a readable MCAP file" in capsys.readouterr().err
    empty = tmp_path / "empty.mcap"
    Recorder(empty, "f").close()
    assert sim_main(["replay", str(empty), *bus]) == 2
    assert "nothing to replay" in capsys.readouterr().err
    assert sim_main(["replay", str(empty)]) == 2  # no endpoint: would replay to no one
    assert "no way to reach the fleet" in capsys.readouterr().err
    assert sim_main(["replay", str(empty), *bus, "--speed", "-1"]) == 2
    assert "--speed must be a finite number >= 0" in capsys.readouterr().err
    # a report says the same about the same files
    assert sim_main(["report", str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip().endswith("missing.mcap: no such file")


def test_replay_to_an_unreachable_router_is_exit_2(tmp_path: Path):
    from companion.monitor.record import Recorder
    from companion.schema import SCHEMA_VERSION, MissionGo, encode

    path = tmp_path / "one.mcap"
    recorder = Recorder(path, "f")
    recorder.record_sample("fleet/f/mission", encode(MissionGo(SCHEMA_VERSION, 1.0)))
    recorder.close()
    proc = subprocess.run([sys.executable, "-m", "sim.cli", "replay", str(path), "--insecure", "--mode",
                           "client", "--connect", f"tcp/127.0.0.1:{free_tcp_port()}"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "cannot join the bus (client" in proc.stderr


def test_a_replay_nobody_hears_says_so(tmp_path: Path):
    from companion.monitor.record import Recorder
    from companion.schema import SCHEMA_VERSION, MissionGo, encode

    path = tmp_path / "one.mcap"
    recorder = Recorder(path, "f")
    recorder.record_sample("fleet/f/mission", encode(MissionGo(SCHEMA_VERSION, 1.0)))
    recorder.close()
    proc = subprocess.run([sys.executable, "-m", "sim.cli", "replay", str(path), "--insecure", "--fleet", "g",
                           "--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--wait-s", "0.2"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert "warning: nothing subscribes to fleet/g/mission after 0.2 s" in proc.stderr
    assert proc.stdout.strip().endswith("replayed 1 messages from " + str(path)
                                        + " - no subscriber was there at the end")
