"""MAVSDK's own refusals during setup (an arm, a takeoff altitude, a parameter PX4 will not
take) end the daemon as any setup failure does: a ``setup_failed`` line naming the error,
exit code 1, not a traceback (one escaped from ``set_takeoff_altitude`` on a loaded machine)."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest
from mavsdk.plugins.action import ActionError

from companion.config import load_config
from companion.daemon import Daemon

pytestmark = pytest.mark.timeout(60)

FLEET = """
[fleet]
name = "refusal"
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:0"]
insecure = true
[[vehicles]]
id = 0
start = [0.0, 0.0, -3.0]
target = [0.0, 0.0, -3.0]
mavlink_url = "udpin://127.0.0.1:9"
"""


class _Refused:
    """What MAVSDK's ActionResult carries, enough for ActionError's message."""

    name = "COMMAND_DENIED"


def test_a_mavsdk_refusal_in_setup_is_a_setup_failure_with_its_reason(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET)
    d = Daemon(load_config(path, 0))

    async def refused_setup() -> None:
        raise ActionError(_Refused(), "set_takeoff_altitude()", 5.0)

    monkeypatch.setattr(d, "_setup", refused_setup)
    caplog.set_level(logging.INFO)
    assert asyncio.run(d.run(asyncio.Event())) == 1
    why = [r.fields["why"] for r in caplog.records if r.getMessage() == "setup_failed"]
    assert why and why[0].startswith("ActionError: ") and "set_takeoff_altitude" in why[0], why
